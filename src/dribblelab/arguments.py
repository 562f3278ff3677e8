"""What each command argument is, and the one check every command's config passes
before any work starts.

A config field says its role in its annotation (``Annotated[Path | None,
OUTPUT_DIR]``); :func:`check_arguments` reads those roles and refuses, with one line
naming the argument and what to do, a path that cannot serve (an input that is
missing, empty or of the wrong kind; an output under a regular file or in a folder
that cannot be written), a count that is not positive, a negative amount, and any
float that is NaN or infinite. ``dribble`` runs it before dispatching, so no env is
built and no checkpoint read for a request that cannot succeed. Light on purpose:
``configs.py`` imports it, and ``dribble --help`` must answer at once.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Annotated, Any, Literal, get_args, get_origin, get_type_hints

import tyro

from dribblelab.errors import DribbleError

RoleKind = Literal[
  "input_file",
  "input_dir",
  "input_path",
  "output_dir",
  "output_file",
  "input_output_dir",
  "count",
  "non_negative",
  "positive",
  "fraction",
  "port",
]


@dataclass(frozen=True)
class Role:
  """An argument's role, as annotation metadata (tyro ignores it)."""

  kind: RoleKind


INPUT_FILE = Role("input_file")
"""A file the command reads: it must exist, be a file and not be empty."""
INPUT_DIR = Role("input_dir")
"""A folder the command reads."""
INPUT_PATH = Role("input_path")
"""A file or a folder the command reads."""
OUTPUT_DIR = Role("output_dir")
"""A folder the command writes into, created if missing."""
OUTPUT_FILE = Role("output_file")
"""A file the command writes (its folder created if missing)."""
INPUT_OUTPUT_DIR = Role("input_output_dir")
"""A folder the command reads and then writes into."""
COUNT = Role("count")
"""A whole number of things: at least 1."""
NON_NEGATIVE = Role("non_negative")
"""An amount or index that may be 0 but not below."""
POSITIVE = Role("positive")
"""A size, rate or duration: above 0."""
FRACTION = Role("fraction")
"""A share: between 0 and 1."""
PORT = Role("port")
"""A TCP port: 1 to 65535, or 0 for one the system picks."""


def flag_of(field_name: str, hint: Any) -> str:
  """How the user spells the argument: ``--num-envs``, or ``CHECKPOINT`` for a
  positional one (tyro's own spelling)."""
  for meta in _metadata(hint):
    if meta is tyro.conf.Positional:
      return field_name.upper()
    name = getattr(meta, "name", None)
    if isinstance(name, str) and type(meta).__name__ == "_ArgConfig":
      return f"--{name.replace('_', '-')}"
  return f"--{field_name.replace('_', '-')}"


def roles_of(hint: Any) -> tuple[Role, ...]:
  return tuple(meta for meta in _metadata(hint) if isinstance(meta, Role))


def _metadata(hint: Any) -> tuple[Any, ...]:
  if get_origin(hint) is Annotated:
    return get_args(hint)[1:]
  return ()


def _values(value: Any) -> list[Any]:
  """A field's value as a list (tuples and lists of values are checked each)."""
  if value is None:
    return []
  if isinstance(value, (tuple, list)):
    return [v for v in value if v is not None]
  return [value]


def check_arguments(cfg: Any) -> None:
  """Raise :class:`DribbleError` for the first argument of ``cfg`` (a command's
  config dataclass) that cannot serve; see the module docstring."""
  hints = get_type_hints(type(cfg), include_extras=True)
  for field in fields(cfg):
    hint = hints[field.name]
    flag = flag_of(field.name, hint)
    roles = roles_of(hint)
    for value in _values(getattr(cfg, field.name)):
      if isinstance(value, float) and not math.isfinite(value):
        raise DribbleError(f"{flag} {value}: give a finite number.")
      for role in roles:
        _check(role, value, flag)


def _check(role: Role, value: Any, flag: str) -> None:
  kind = role.kind
  if kind in ("count", "non_negative", "positive", "fraction", "port"):
    _check_number(kind, value, flag)
  elif kind == "input_file":
    _require_input(Path(value), flag, want_file=True)
  elif kind == "input_dir":
    _require_input(Path(value), flag, want_file=False)
  elif kind == "input_path":
    _require_input(Path(value), flag, want_file=None)
  elif kind == "output_dir":
    require_writable_dir(Path(value), flag)
  elif kind == "output_file":
    require_writable_file(Path(value), flag)
  elif kind == "input_output_dir":
    _require_input(Path(value), flag, want_file=False)
    require_writable_dir(Path(value), flag)


def _check_number(kind: str, value: float, flag: str) -> None:
  bounds = {
    "count": (value >= 1, "give a whole number of at least 1"),
    "non_negative": (value >= 0, "give 0 or more"),
    "positive": (value > 0, "give a number above 0"),
    "fraction": (0 <= value <= 1, "give a share between 0 and 1"),
    "port": (
      0 <= value <= 65535,
      "give a TCP port between 1 and 65535 (0: any free one)",
    ),
  }
  ok, advice = bounds[kind]
  if not ok:
    raise DribbleError(f"{flag} {value}: {advice}.")


def _require_input(path: Path, flag: str, want_file: bool | None) -> None:
  if not path.exists():
    raise DribbleError(f"{flag} {path}: no such file or folder; check the path.")
  if want_file is True and not path.is_file():
    raise DribbleError(f"{flag} {path}: is a folder; give a file.")
  if want_file is False and not path.is_dir():
    raise DribbleError(f"{flag} {path}: is a file; give a folder.")
  if path.is_file():
    if not os.access(path, os.R_OK):
      raise DribbleError(f"{flag} {path}: cannot be read; check its permissions.")
    if path.stat().st_size == 0:
      raise DribbleError(
        f"{flag} {path}: the file is empty (an interrupted copy or write?); "
        "give a complete one."
      )


def _nearest_existing(path: Path) -> Path:
  """``path`` or its nearest ancestor that exists."""
  path = path.absolute()
  while not path.exists() and path != path.parent:
    path = path.parent
  return path


def _can_write_in(folder: Path) -> bool:
  """Whether a file can be created in ``folder``, tried for real (permission
  bits say nothing for root, nor for read-only or immutable folders)."""
  try:
    with tempfile.TemporaryFile(dir=folder):
      return True
  except OSError:
    return False


def require_writable_dir(path: Path, flag: str) -> None:
  """Refuse ``path`` as an output folder unless it is one that can be written, or
  can be created under its nearest existing ancestor."""
  existing = _nearest_existing(path)
  if existing == path.absolute() and not existing.is_dir():
    raise DribbleError(f"{flag} {path}: is a file, not a folder; give a folder.")
  if not existing.is_dir():
    raise DribbleError(
      f"{flag} {path}: cannot be created, '{existing}' is a file; give a path "
      "under a folder."
    )
  if not _can_write_in(existing):
    raise DribbleError(
      f"{flag} {path}: '{existing}' cannot be written; give a folder you can "
      "write to, or change its permissions."
    )


def require_writable_file(path: Path, flag: str) -> None:
  """Refuse ``path`` as an output file if it is a folder or its folder cannot be
  written or created."""
  if path.is_dir():
    raise DribbleError(f"{flag} {path}: is a folder; give a file name.")
  require_writable_dir(path.parent if str(path.parent) else Path("."), flag)
