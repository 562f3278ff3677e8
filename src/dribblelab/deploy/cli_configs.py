"""CLI entries of the deployment commands: export, play, video, bench."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import tyro

from dribblelab.deploy.export import ExportConfig
from dribblelab.deploy.play import DEFAULT_HOST, DEFAULT_PORT
from dribblelab.sim import SimBackend


@dataclass
class PlayConfig:
  """Watch a policy in mjlab's viewer on one evaluation condition."""

  checkpoint: Annotated[Path | None, tyro.conf.Positional] = None
  """A stage or distilled checkpoint; omit with --policy random or zero."""
  policy: str = "auto"
  condition: str = "attacker"
  """no_obstacle, static or attacker."""
  num_envs: int = 1
  viewer: str = "auto"
  """auto (native with a display, else viser), native or viser."""
  host: str = DEFAULT_HOST
  """Address the viser web viewer listens on. The default, loopback, keeps it on
  this machine: it has no authentication. To watch from another machine, tunnel
  it (`ssh -L 8080:127.0.0.1:8080 user@machine`, then open http://127.0.0.1:8080
  there) rather than pass 0.0.0.0, which opens it to the whole network."""
  port: int = DEFAULT_PORT
  """Port of the viser web viewer (the next free one if it is taken; 0: any)."""
  device: str = "auto"
  sim: SimBackend = "auto"
  """Physics backend: auto (Warp on CUDA, MuJoCo C on the CPU), warp or mujoco."""
  num_steps: int | None = None
  """Stop after this many steps (default: run until closed)."""


@dataclass
class VideoConfig:
  """Render one evaluation trial to MP4 (chase camera, head depth inset)."""

  checkpoint: Annotated[Path | None, tyro.conf.Positional] = None
  policy: str = "auto"
  condition: str = "attacker"
  seed: int = 0
  trial: int = 0
  seconds: float = 30.0
  """Longest video; it stops earlier when the trial ends."""
  out: Path = Path("videos")
  device: str = "auto"
  sim: SimBackend = "auto"
  """Physics backend: auto (Warp on CUDA, MuJoCo C on the CPU), warp or mujoco."""


@dataclass
class BenchConfig:
  """Measure env-steps/s of our tasks on each physics backend side by side, where a
  step's time goes, PPO training throughput and the deployable policy's latency."""

  env_counts: list[int] = field(default_factory=lambda: [64, 256])
  """Parallel env counts to time each task at."""
  steps: int = 20
  """Timed steps per task and env count (after 3 warm-up steps)."""
  sims: list[str] = field(default_factory=lambda: ["warp", "mujoco"])
  """Backends to compare in the same run (warp, mujoco)."""
  tasks: list[str] = field(
    default_factory=lambda: [
      "Dribble-T1-Stage0",
      "Dribble-T1-Stage3",
      "Dribble-T1-Depth",
    ]
  )
  """Registered task ids to time (mjlab's Mjlab-Velocity-Flat-Unitree-G1 works too)."""
  train_envs: int | None = None
  """Also time stage-0 PPO training at this many envs on each backend."""
  train_iterations: int = 3
  """Timed PPO iterations (after one warm-up iteration)."""
  repeats: int = 200
  """Timed policy calls for the latency percentiles."""
  device: str = "auto"
  """auto (CUDA if available), cpu, or a torch device such as cuda:1."""
  out: Path | None = None
  """Markdown file to append the table to (default: print only)."""


def _export(cfg: ExportConfig) -> None:
  from dribblelab.deploy.export import export

  for path in export(cfg):
    print(f"[dribble] wrote {path}")


def _play(cfg: PlayConfig) -> None:
  from dribblelab.deploy.play import play

  play(
    cfg.checkpoint,
    cfg.policy,
    cfg.condition,
    cfg.num_envs,
    cfg.viewer,
    cfg.device,
    cfg.num_steps,
    port=cfg.port,
    host=cfg.host,
    sim=cfg.sim,
  )


def _video(cfg: VideoConfig) -> None:
  from dribblelab.eval.video import render_trial
  from dribblelab.train.phase1 import resolve_device

  path = render_trial(
    cfg.checkpoint,
    cfg.policy,
    cfg.condition,
    cfg.seed,
    cfg.trial,
    cfg.seconds,
    cfg.out,
    resolve_device(cfg.device),
    sim=cfg.sim,
  )
  print(f"[dribble] wrote {path}")


def _bench(cfg: BenchConfig) -> None:
  from dribblelab.deploy.bench import bench

  bench(
    cfg.env_counts,
    cfg.steps,
    cfg.repeats,
    cfg.device,
    cfg.out,
    cfg.sims,
    cfg.tasks,
    cfg.train_envs,
    cfg.train_iterations,
  )


def deploy_commands() -> dict[str, tuple[type, Any]]:
  return {
    "export": (ExportConfig, _export),
    "play": (PlayConfig, _play),
    "video": (VideoConfig, _video),
    "bench": (BenchConfig, _bench),
  }
