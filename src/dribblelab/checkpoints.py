"""Checkpoint files: atomic writes, validated reads, the run directory layout."""

from __future__ import annotations

import hashlib
import pickle
import re
import warnings
from pathlib import Path
from typing import Any

import torch

from dribblelab.errors import DribbleError, MissingInputError
from dribblelab.files import atomic_output

META_KEY = "dribblelab"
"""Key under a checkpoint's ``infos`` that holds our metadata."""
FINAL_NAME = "final.pt"
_MODEL_RE = re.compile(r"^model_(\d+)\.pt$")
_REFUSED_GLOBAL_RE = re.compile(r"GLOBAL (\S+)")
_SHA256_RE = re.compile(r"[0-9a-f]{64}")
TRAINING_VISUAL_KEY = "training_visual_state_dict"
"""Where a checkpoint of a phase 2 that averages its module's weights keeps the raw
weights, which Adam's moments belong to; ``visual_state_dict`` holds the average
(:mod:`dribblelab.train.module_average`)."""
_STATE_DICT_KEYS = (
  "actor_state_dict",
  "critic_state_dict",
  "visual_state_dict",
  TRAINING_VISUAL_KEY,
)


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
  with atomic_output(path) as tmp:
    torch.save(obj, tmp)


def load_checkpoint(path: Path, what: str = "checkpoint") -> dict[str, Any]:
  """Load a dribblelab checkpoint or raise :class:`DribbleError` saying why not.

  ``weights_only=True`` restricts unpickling to tensors, numbers, strings and
  plain containers, so a crafted file is refused instead of running its code;
  every checkpoint this project (and rsl_rl) writes is made of those alone."""
  if not path.is_file():
    raise DribbleError(
      f"{what} '{path}' does not exist: check the path or train it first."
    )
  try:
    with warnings.catch_warnings():
      # A plain pickle.dump file trips a protocol warning; the verdict below says
      # all there is to say about such a file.
      warnings.filterwarnings("ignore", "Detected pickle protocol", UserWarning)
      data = torch.load(path, map_location="cpu", weights_only=True)
  except pickle.UnpicklingError as exc:
    # The safe unpickler names the global it refused (e.g. posix.system); any
    # other refusal is an opcode it does not read, so the file is just foreign.
    refused = _REFUSED_GLOBAL_RE.search(str(exc))
    if refused is None:
      raise _unreadable(path, what, exc) from exc
    raise DribbleError(
      f"{what} '{path}' holds Python objects beyond tensors, numbers, strings, "
      f"lists and dicts ({refused.group(1)}), which loading could run as code; it "
      "was not loaded: use a checkpoint written by dribblelab or rsl_rl."
    ) from exc
  except Exception as exc:  # torch raises many types for a bad file
    raise _unreadable(path, what, exc) from exc
  _check_layout(data, path, what)
  return data


def _unreadable(path: Path, what: str, exc: Exception) -> DribbleError:
  return DribbleError(
    f"{what} '{path}' is not a readable PyTorch checkpoint ({type(exc).__name__}): "
    "it is corrupted or not a checkpoint; point to another file."
  )


def _is_state_dict(value: Any) -> bool:
  return isinstance(value, dict) and all(
    isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in value.items()
  )


def _check_layout(data: Any, path: Path, what: str) -> None:
  """Refuse a well-formed file that is not ours before any code indexes into it."""
  foreign = "it is not a dribblelab or rsl_rl checkpoint; point to another file."
  if not isinstance(data, dict):
    raise DribbleError(
      f"{what} '{path}' holds no policy (a {type(data).__name__}, not a dict of "
      f"state dicts): {foreign}"
    )
  if "actor_state_dict" not in data:
    raise DribbleError(
      f"{what} '{path}' holds no policy (no 'actor_state_dict'): {foreign}"
    )
  for key in _STATE_DICT_KEYS:
    if key in data and not _is_state_dict(data[key]):
      raise DribbleError(
        f"{what} '{path}' has a malformed '{key}' (not a name -> tensor mapping): "
        f"{foreign}"
      )
  infos = data.get("infos")
  if not isinstance(infos, dict | None) or not isinstance(
    (infos or {}).get(META_KEY), dict | None
  ):
    raise DribbleError(f"{what} '{path}' has malformed 'infos': {foreign}")
  if "iter" in data and not isinstance(data["iter"], int):
    raise DribbleError(f"{what} '{path}' has a non-integer 'iter': {foreign}")


def file_sha256(path: Path) -> str:
  """Hex SHA-256 of a file, read in 1 MiB blocks."""
  digest = hashlib.sha256()
  with path.open("rb") as f:
    for block in iter(lambda: f.read(1 << 20), b""):
      digest.update(block)
  return digest.hexdigest()


def verify_sha256(path: Path, expected: str) -> None:
  """Raise :class:`DribbleError` unless ``path`` hashes to ``expected`` (hex).

  For shipped models listed in a manifest: a mismatch means the download was
  truncated, corrupted or replaced, so the file must not be used."""
  want = expected.strip().lower()
  if not _SHA256_RE.fullmatch(want):
    raise DribbleError(
      f"expected sha256 {expected!r} for '{path}' is not 64 hex digits: fix the "
      "manifest entry."
    )
  if not path.is_file():
    raise MissingInputError(
      f"'{path}' does not exist: download it again or check the path."
    )
  got = file_sha256(path)
  if got != want:
    raise DribbleError(
      f"'{path}' has sha256 {got}, but {want} was expected: the file is corrupted, "
      "truncated or not the one listed; delete it and download it again."
    )


def infer_kind(data: dict[str, Any]) -> str:
  """A distilled checkpoint carries the visual module; a phase-1 one does not."""
  return "deployable" if "visual_state_dict" in data else "privileged"


def checkpoint_meta(data: dict[str, Any]) -> dict[str, Any]:
  infos = data.get("infos") or {}
  return dict(infos.get(META_KEY) or {})


def _latest(interval: Path, final: Path) -> Path:
  """``final`` where it saved a later iteration than the last interval checkpoint
  ``interval`` (a run extended past its budget goes on from its last iteration,
  not from up to a save interval before it), else ``interval``."""
  if not final.is_file():
    return interval
  match = _MODEL_RE.match(interval.name)
  assert match is not None, interval
  saved = load_checkpoint(final, "final checkpoint").get("iter")
  return final if isinstance(saved, int) and saved > int(match.group(1)) else interval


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
    return _latest(checkpoints[-1], directory / FINAL_NAME)
  if not overwrite and ((directory / FINAL_NAME).exists() or checkpoints):
    raise DribbleError(
      f"{what} already has checkpoints in '{directory}': pass --resume to continue it, "
      "--overwrite to replace it, or choose another --run-dir."
    )
  return None
