"""A session on one transport: episodes of the 50 Hz loop, faults ending in
damping, Ctrl-C too, and a log of what was computed."""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dribblelab.robot.command import TargetTracker
from dribblelab.robot.runtime import Fault, PolicySession, Runtime
from dribblelab.robot.sidecar import Sidecar
from dribblelab.robot.transports import Episode, Transport

log = logging.getLogger("dribblelab.robot")


@dataclass
class SessionSummary:
  episodes: int = 0
  steps: int = 0
  faults: list[str] = field(default_factory=list)
  clamped_targets: int = 0
  interrupted: bool = False
  step_ms_median: float | None = None


def _report(info) -> dict[str, np.ndarray]:
  """What the runtime tells a simulator besides the targets: the module's
  estimates (for the records' perception errors) and the command it computed."""
  out = info.outputs
  return {
    "ball_pos": out["ball_pos"][0],
    "ball_vel": out["ball_vel"][0],
    "obstacle_pos": out["obstacle_pos"][0],
    "obstacle_vel": out["obstacle_vel"][0],
    "ball_command_b": info.ball_command_b,
  }


def run_session(
  sidecar: Sidecar,
  onnx_path: Path,
  transport: Transport,
  first_episode: Episode | None = None,
  max_steps: int | None = None,
  log_path: Path | None = None,
  clamp: bool = True,
) -> SessionSummary:
  """Run until the transport ends the session (a simulator's last trial), a fault
  on a real robot, Ctrl-C, or ``max_steps``. A real robot's episode is
  ``first_episode`` (its target and speed from the command line)."""
  session = PolicySession(onnx_path, sidecar)
  summary = SessionSummary()
  runtime: Runtime | None = None
  durations: list[float] = []
  log_file = log_path.open("w") if log_path is not None else None

  def begin(episode: Episode) -> Runtime:
    tracker = TargetTracker(
      episode.target_xy, episode.speed_mps, sidecar.success_radius_m
    )
    summary.episodes += 1
    log.info(
      "episode %s: target %s, speed %.2f m/s",
      episode.label,
      episode.target_xy,
      episode.speed_mps,
    )
    return Runtime(sidecar, session, tracker, clamp=clamp)

  transport.start()
  try:
    if first_episode is not None:
      runtime = begin(first_episode)
    next_tick = time.monotonic()
    while max_steps is None or summary.steps < max_steps:
      reading = transport.next()
      if reading is None:
        break
      if isinstance(reading, Episode):
        runtime = begin(reading)
        continue
      if runtime is None:
        # After a fault the simulated robot stays in damping until its trial ends
        # and the next episode begins.
        transport.damp()
        continue
      started = time.perf_counter()
      try:
        info = runtime.step(reading)
      except Fault as fault:
        summary.faults.append(str(fault))
        log.warning("fault: %s; damping", fault)
        transport.damp()
        if transport.realtime:
          break  # a real robot stays in damping until a person restarts it
        runtime = None  # a simulator ends the trial and announces the next
        continue
      durations.append((time.perf_counter() - started) * 1e3)
      summary.steps += 1
      summary.clamped_targets += info.clamped
      transport.send(info.command, _report(info))
      if log_file is not None:
        row = {
          "step": summary.steps,
          "q_target": info.command.q.round(4).tolist(),
          "ball_command_b": info.ball_command_b.round(4).tolist(),
          "ball_pos_b": info.ball_pos_b.round(4).tolist(),
          "ball_visible": round(info.ball_visible, 3),
        }
        log_file.write(json.dumps(row) + "\n")
      if transport.realtime:
        next_tick += sidecar.period_s
        now = time.monotonic()
        if now > next_tick:
          # Late (a slow step): start the next period now rather than run the
          # missed ones back to back, which would advance the gait clock and the
          # head's rate limit faster than time.
          log.debug("control step overran by %.1f ms", (now - next_tick) * 1e3)
          next_tick = now
        time.sleep(max(0.0, next_tick - now))
  except KeyboardInterrupt:
    summary.interrupted = True
    log.warning("interrupted; damping")
    transport.damp()
  finally:
    transport.close()
    if log_file is not None:
      log_file.close()
  if durations:
    summary.step_ms_median = float(np.median(durations))
  return summary
