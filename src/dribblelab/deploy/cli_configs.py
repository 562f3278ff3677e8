"""CLI entries of the deployment commands: export, play, video, bench."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import tyro

from dribblelab.deploy.export import ExportConfig
from dribblelab.deploy.play import DEFAULT_HOST, DEFAULT_PORT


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


@dataclass
class BenchConfig:
  """Measure env-steps/s against mjlab's G1 velocity task, the render share of a
  depth step, and the deployable policy's latency; append them to a Markdown file."""

  env_counts: list[int] = field(default_factory=lambda: [4, 16])
  steps: int = 40
  """Timed steps per env count (after 3 warm-up steps)."""
  repeats: int = 200
  """Timed policy calls for the latency percentiles."""
  device: str = "auto"
  out: Path | None = Path("docs/benchmarks.md")
  """Markdown file the table is appended to (None: print only)."""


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
  )
  print(f"[dribble] wrote {path}")


def _bench(cfg: BenchConfig) -> None:
  from dribblelab.deploy.bench import bench

  bench(cfg.env_counts, cfg.steps, cfg.repeats, cfg.device, cfg.out)


def deploy_commands() -> dict[str, tuple[type, Any]]:
  return {
    "export": (ExportConfig, _export),
    "play": (PlayConfig, _play),
    "video": (VideoConfig, _video),
    "bench": (BenchConfig, _bench),
  }
