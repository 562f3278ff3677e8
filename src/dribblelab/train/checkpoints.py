"""Checkpoint files: atomic writes, validated reads, the run directory layout."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import torch

from dribblelab.errors import DribbleError

META_KEY = "dribblelab"
"""Key under a checkpoint's ``infos`` that holds our metadata."""
FINAL_NAME = "final.pt"
_MODEL_RE = re.compile(r"^model_(\d+)\.pt$")


def stage_dir(run_dir: Path, stage: int | str) -> Path:
  """``RUN/stage0`` ... ``RUN/stage3``; the walking stage lives in ``RUN/walk``."""
  return run_dir / (stage if isinstance(stage, str) else f"stage{stage}")


def final_checkpoint(run_dir: Path, stage: int | str) -> Path:
  return stage_dir(run_dir, stage) / FINAL_NAME


def interval_checkpoints(directory: Path) -> list[Path]:
  """``model_<it>.pt`` files, oldest iteration first."""
  if not directory.is_dir():
    return []
  found = [
    (int(m.group(1)), p) for p in directory.iterdir() if (m := _MODEL_RE.match(p.name))
  ]
  return [p for _, p in sorted(found)]


def atomic_save(obj: dict[str, Any], path: Path) -> None:
  """Write to a temporary file, then rename: a kill mid-write never leaves a torn
  checkpoint under the real name."""
  path.parent.mkdir(parents=True, exist_ok=True)
  tmp = path.with_name(path.name + ".tmp")
  torch.save(obj, tmp)
  os.replace(tmp, path)


def load_checkpoint(path: Path, what: str = "checkpoint") -> dict[str, Any]:
  """Load a dribblelab checkpoint or raise :class:`DribbleError` saying why not."""
  if not path.is_file():
    raise DribbleError(
      f"{what} '{path}' does not exist: check the path or train it first."
    )
  try:
    data = torch.load(path, map_location="cpu", weights_only=False)
  except Exception as exc:  # torch raises many types for a bad file
    raise DribbleError(
      f"{what} '{path}' is not a readable PyTorch checkpoint ({type(exc).__name__}): "
      "it is corrupted or not a checkpoint; point to another file."
    ) from exc
  if not isinstance(data, dict) or "actor_state_dict" not in data:
    raise DribbleError(
      f"{what} '{path}' holds no policy (no 'actor_state_dict'): it is not a "
      "dribblelab or rsl_rl checkpoint."
    )
  return data


def checkpoint_meta(data: dict[str, Any]) -> dict[str, Any]:
  infos = data.get("infos") or {}
  return dict(infos.get(META_KEY) or {})


def resume_point(
  directory: Path, resume: bool, overwrite: bool, what: str
) -> Path | None:
  """The checkpoint to resume from, or None to start afresh; refuses any request
  that would lose finished work or resume from nothing."""
  if resume and overwrite:
    raise DribbleError("--resume and --overwrite contradict each other: pick one.")
  checkpoints = interval_checkpoints(directory)
  if resume:
    if not checkpoints:
      raise DribbleError(
        f"--resume: '{directory}' has no model_<it>.pt checkpoint to resume from; "
        "drop --resume."
      )
    return checkpoints[-1]
  if not overwrite and ((directory / FINAL_NAME).exists() or checkpoints):
    raise DribbleError(
      f"{what} already has checkpoints in '{directory}': pass --resume to continue it, "
      "--overwrite to replace it, or choose another --run-dir."
    )
  return None
