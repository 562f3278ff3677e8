"""`dribble robot`: the runtime on a transport, from the command line's config."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import numpy as np

import dribblelab
from dribblelab.arguments import require_writable_dir
from dribblelab.errors import DribbleError
from dribblelab.files import atomic_write_text
from dribblelab.robot import wire
from dribblelab.robot.session import SessionSummary, run_session
from dribblelab.robot.sidecar import SidecarError, load_sidecar
from dribblelab.robot.transports import (
  BoosterTransport,
  Episode,
  RealSenseDepth,
  SimTransport,
)

MODELS_DIR = Path(dribblelab.__file__).parent / "models"
"""The shipped policies (found by path: importing dribblelab.shipped would load
torch through the checkpoint reader)."""
HEAVY_MODULES = ("torch", "mjlab", "mujoco_warp", "warp")


def policy_files(cfg) -> tuple[Path, Path]:
  """The ONNX file and its sidecar for ``cfg``'s --onnx or --policy."""
  onnx = cfg.onnx if cfg.onnx is not None else MODELS_DIR / f"{cfg.policy}.onnx"
  sidecar = onnx.with_suffix(".json")
  for path, what in ((onnx, "ONNX export"), (sidecar, "sidecar")):
    if not path.is_file():
      raise DribbleError(
        f"{what} '{path}' does not exist: export the policy (`dribble export`) or "
        "pass --onnx FILE with its .json beside it."
      )
  return onnx, sidecar


def _sim_server(cfg, onnx: Path, out: Path) -> subprocess.Popen:
  """The simulated robot, in a process of its own (it imports torch and mjlab;
  this one does not)."""
  args = [
    sys.executable,
    "-m",
    "dribblelab.eval.robot_sim",
    "--out",
    str(out),
    "--onnx",
    str(onnx),
    "--conditions",
    *cfg.conditions,
    "--first-seed",
    str(cfg.first_seed),
    "--seeds",
    str(cfg.seeds),
    "--trials",
    str(cfg.trials),
    "--latency-steps",
    str(cfg.latency_steps),
    "--joint-noise-rad",
    str(cfg.joint_noise_rad),
    "--gyro-noise",
    str(cfg.gyro_noise),
    "--depth-noise",
    str(cfg.depth_noise),
    "--odom-drift",
    str(cfg.odom_drift),
    "--clamp" if cfg.clamp else "--no-clamp",
  ]
  # Its own session: Ctrl-C reaches the runtime only, which damps and hangs up;
  # the simulator then keeps the records so far and exits.
  return subprocess.Popen(
    args, stdout=subprocess.PIPE, text=True, start_new_session=True
  )


def _port_of(server: subprocess.Popen) -> int:
  assert server.stdout is not None
  for line in server.stdout:
    if line.startswith("PORT "):
      return int(line.split()[1])
  raise DribbleError(
    f"the simulated robot exited ({server.wait()}) before it listened; see its "
    "messages above."
  )


def run_robot(cfg) -> list[str]:
  """Run the session ``cfg`` asks for; returns what to tell the user. Transport
  failures become one-line errors."""
  try:
    return _run_robot(cfg)
  except ImportError as exc:
    raise DribbleError(
      f"{exc.name or exc}: the booster transport needs Booster's SDK and "
      'pyrealsense2; install them with `pip install -e ".[robot]"`.'
    ) from exc
  except wire.WireError as exc:
    raise DribbleError(f"the link to the robot broke: {exc}.") from exc
  except (OSError, ValueError) as exc:
    raise DribbleError(f"the robot transport failed: {exc}.") from exc


def _run_robot(cfg) -> list[str]:
  logging.basicConfig(level=logging.INFO, format="[robot] %(message)s")
  onnx, sidecar_path = policy_files(cfg)
  try:
    sidecar = load_sidecar(sidecar_path)
  except SidecarError as exc:
    raise DribbleError(str(exc)) from exc
  low, high = sidecar.ball_speed_range_mps
  if cfg.transport == "booster" and not low <= cfg.speed <= high:
    raise DribbleError(
      f"--speed {cfg.speed}: the policy was trained on ball speeds {low}-{high} m/s; "
      "give one in that range."
    )
  if cfg.transport == "booster" and not cfg.clamp:
    raise DribbleError(
      "--no-clamp is for the simulated robot only: a T1 always clamps."
    )
  out = cfg.out if cfg.out is not None else Path("runs") / "robot" / cfg.transport
  require_writable_dir(out, "--out")
  out.mkdir(parents=True, exist_ok=True)
  if cfg.transport == "sim":
    server = _sim_server(cfg, onnx, out)
    try:
      transport = SimTransport("127.0.0.1", _port_of(server))
      summary = run_session(
        sidecar,
        onnx,
        transport,
        max_steps=cfg.max_steps,
        log_path=out / "runtime.jsonl",
        clamp=cfg.clamp,
      )
    finally:
      if cfg.max_steps is not None:
        server.terminate()
      code = server.wait()
    if code not in (0, -15):
      raise DribbleError(f"the simulated robot failed (exit status {code}).")
  else:
    depth = RealSenseDepth(sidecar.depth.height, sidecar.depth.width)
    transport = BoosterTransport(
      cfg.iface, len(sidecar.joint_order), depth, cfg.dry_run
    )
    episode = Episode(np.array(cfg.target, dtype=np.float64), cfg.speed, "robot")
    summary = run_session(
      sidecar,
      onnx,
      transport,
      first_episode=episode,
      max_steps=cfg.max_steps,
      log_path=out / "runtime.jsonl",
    )
  return _write_summary(summary, out, onnx)


def _write_summary(summary: SessionSummary, out: Path, onnx: Path) -> list[str]:
  loaded = [name for name in HEAVY_MODULES if name in sys.modules]
  report = {
    "onnx": str(onnx),
    "episodes": summary.episodes,
    "steps": summary.steps,
    "faults": summary.faults,
    "clamped_targets": summary.clamped_targets,
    "interrupted": summary.interrupted,
    "step_ms_median": summary.step_ms_median,
    "runtime_process_imported": loaded,
  }
  atomic_write_text(out / "runtime_summary.json", json.dumps(report, indent=2) + "\n")
  lines = [
    f"{summary.episodes} episodes, {summary.steps} control steps, "
    f"{len(summary.faults)} faults, median step {summary.step_ms_median or 0:.1f} ms",
    f"wrote {out / 'runtime_summary.json'}",
  ]
  if (out / "trials.jsonl").is_file():
    lines.append(f"records in {out / 'trials.jsonl'} (`dribble report {out}`)")
  return lines
