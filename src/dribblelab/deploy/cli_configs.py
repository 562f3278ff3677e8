"""CLI entries of the deployment commands: export, play, video, bench. Their configs
live in :mod:`dribblelab.configs`; the work is imported only once a command runs."""

from __future__ import annotations

from typing import Any

from dribblelab.configs import BenchConfig, ExportConfig, PlayConfig, VideoConfig

__all__ = ["BenchConfig", "ExportConfig", "PlayConfig", "VideoConfig"]


def _export(cfg: ExportConfig) -> None:
  from dribblelab.deploy.export import export

  for path in export(cfg):
    print(f"[dribble] wrote {path}")


def _play(cfg: PlayConfig) -> None:
  from dribblelab.deploy.play import play

  play(cfg)


def _video(cfg: VideoConfig) -> None:
  from dribblelab.eval.video import render_trial

  print(f"[dribble] wrote {render_trial(cfg)}")


def _bench(cfg: BenchConfig) -> None:
  from dribblelab.bench import bench

  bench(cfg)


def deploy_commands() -> dict[str, tuple[type, Any]]:
  return {
    "export": (ExportConfig, _export),
    "play": (PlayConfig, _play),
    "video": (VideoConfig, _video),
    "bench": (BenchConfig, _bench),
  }
