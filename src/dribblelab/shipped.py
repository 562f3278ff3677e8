"""Trained policies shipped inside the package, listed in ``models/manifest.json``.

Each entry names one inference-only checkpoint (actor, and the visual module for
a deployable policy; no critic, no optimizer state) with what a user needs to
trust it: what it is, how long it trained and on what, the command that made it,
and its SHA-256, checked before every load. Nothing is downloaded: the files ship
in the package, so evaluation works offline.

This module is light (no torch at import): the CLI reads the names from here.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Callable

from dribblelab.checkpoints import (
  atomic_save,
  checkpoint_meta,
  file_sha256,
  infer_kind,
  load_checkpoint,
  verify_sha256,
)
from dribblelab.errors import DribbleError, MissingInputError
from dribblelab.files import atomic_write_text
from dribblelab.spec import SHIPPED_NAMES

SHIPPED_DIR = Path(__file__).parent / "models"
MANIFEST_NAME = "manifest.json"

KIND_OF_NAME = {
  "shipped-privileged": "privileged",
  "shipped-deployable": "deployable",
  "shipped-stage3": "privileged",
}
"""The policy kind each shipped name must hold (checked when shipping)."""
INFERENCE_KEYS = ("actor_state_dict", "visual_state_dict", "iter", "infos")
"""What an inference checkpoint keeps; the critic and optimizer state are dropped."""


@dataclass(frozen=True)
class ShippedModel:
  """One manifest entry."""

  name: str
  file: str
  """File name inside the models folder."""
  kind: str
  """privileged (phase 1, needs the ball and obstacle state) or deployable."""
  stage: str
  """The stage (walk, 0-3) or phase2 it was trained in."""
  iterations: int
  """The checkpoint's iteration counter (``iter``): iterations done for phase 1
  (rsl_rl's count), the last iteration's index for phase 2, one less (its 400
  iterations end at 399); ``samples`` counts either way."""
  samples: int | None
  """Environment steps of its own stage or phase 2 (None where unrecorded); the
  stages before it, which it started from, are not counted here (see notes)."""
  train_hours: float | None
  """Wall-clock training time of that stage or phase, in hours (None where
  unrecorded)."""
  sim: str
  """Physics backend it trained on."""
  sha256: str
  command: str
  """The command that trained it."""
  notes: str = ""
  onnx: str = ""
  """Its ONNX export inside the models folder (``dribble export``'s network, with
  a sidecar JSON of the same stem holding the robot-side contract), or "" if none
  was made."""
  onnx_sha256: str = ""


def read_manifest(directory: Path | None = None) -> dict[str, ShippedModel]:
  """The manifest's entries by name (default folder: the package's models/); empty
  when nothing has been shipped."""
  path = (directory or SHIPPED_DIR) / MANIFEST_NAME
  if not path.is_file():
    return {}
  try:
    raw = json.loads(path.read_text())
    known = {f.name for f in fields(ShippedModel)}
    entries = [ShippedModel(**{k: v for k, v in e.items() if k in known}) for e in raw]
  except (ValueError, TypeError) as exc:
    raise DribbleError(
      f"'{path}' is not a valid model manifest ({exc}): restore it from git "
      "(`git checkout -- <path>`) or reinstall dribblelab."
    ) from exc
  return {e.name: e for e in entries}


def write_manifest(entries: dict[str, ShippedModel], directory: Path) -> Path:
  directory.mkdir(parents=True, exist_ok=True)
  path = directory / MANIFEST_NAME
  rows = [asdict(e) for _, e in sorted(entries.items())]
  atomic_write_text(path, json.dumps(rows, indent=2) + "\n")
  return path


def shipped_checkpoint(name: str, directory: Path | None = None) -> Path:
  """The verified file of a shipped policy, or a :class:`DribbleError` saying why
  it cannot be used (not shipped yet, missing, or not the file the manifest lists)."""
  if name not in SHIPPED_NAMES:
    raise DribbleError(
      f"unknown shipped policy '{name}': choose one of {', '.join(SHIPPED_NAMES)}."
    )
  directory = directory or SHIPPED_DIR
  entry = read_manifest(directory).get(name)
  if entry is None:
    raise MissingInputError(
      f"no '{name}' policy has been shipped in '{directory}' yet: train one "
      "(docs/training.md) and pass its checkpoint instead of --policy " + name + "."
    )
  path = directory / entry.file
  verify_sha256(path, entry.sha256)
  return path


def inference_only(data: dict[str, Any]) -> dict[str, Any]:
  """The parts of a checkpoint that a shipped file keeps (``INFERENCE_KEYS``)."""
  return {k: data[k] for k in INFERENCE_KEYS if k in data}


def ship(
  checkpoint: Path,
  name: str,
  command: str,
  directory: Path | None = None,
  notes: str = "",
  overwrite: bool = False,
  export_onnx: Callable[[Path, str, Path], Path] | None = None,
) -> ShippedModel:
  """Copy ``checkpoint``'s inference weights into ``directory`` as ``name`` and
  list them in the manifest; with ``export_onnx`` (weights, name, directory ->
  the ONNX file, as :func:`dribblelab.deploy.export.export_shipped`) also their
  ONNX export. Refuses a name already shipped unless ``overwrite`` (the old file
  would be lost), and a checkpoint of the wrong kind for the name."""
  if name not in SHIPPED_NAMES:
    raise DribbleError(
      f"--name {name} is not a shipped name: choose one of {', '.join(SHIPPED_NAMES)}."
    )
  directory = directory or SHIPPED_DIR
  entries = read_manifest(directory)
  if name in entries and not overwrite:
    raise DribbleError(
      f"'{name}' is already shipped ({entries[name].file}): pass --overwrite to "
      "replace it."
    )
  data = load_checkpoint(checkpoint, "checkpoint")
  kind = infer_kind(data)
  if kind != KIND_OF_NAME[name]:
    raise DribbleError(
      f"'{checkpoint}' holds a {kind} policy, but {name} must be "
      f"{KIND_OF_NAME[name]}: ship it under shipped-{kind}."
    )
  meta = checkpoint_meta(data)
  target = directory / f"{name}.pt"
  atomic_save(inference_only(data), target)
  exported = export_onnx(target, name, directory) if export_onnx else None
  if exported is None:
    # A file of an earlier version of this name would no longer match its weights.
    for suffix in (".onnx", ".json"):
      (directory / f"{name}{suffix}").unlink(missing_ok=True)
  seconds = meta.get("train_seconds")
  entry = ShippedModel(
    name=name,
    file=target.name,
    kind=kind,
    stage="phase2" if meta.get("phase") == 2 else str(meta.get("stage", "unknown")),
    iterations=int(meta.get("iteration", data.get("iter", 0))),
    samples=meta.get("samples"),
    train_hours=None if seconds is None else round(float(seconds) / 3600, 2),
    sim=str(meta.get("sim", "unknown")),
    sha256=file_sha256(target),
    command=command,
    notes=notes,
    onnx=exported.name if exported else "",
    onnx_sha256=file_sha256(exported) if exported else "",
  )
  entries[name] = entry
  write_manifest(entries, directory)
  return entry
