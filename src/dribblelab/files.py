"""Files written whole or not at all, and one writer per output folder.

Every file the project writes for a user (records, checkpoints, shipped models and
their manifest, ONNX exports, sidecars, tables, plots) goes through
:func:`atomic_output` or its two shorthands: the content is written to a hidden
temporary file beside the target, flushed to disk, then renamed over the target,
which POSIX makes atomic. A kill at any moment leaves the old file or the new one,
never a torn one (at worst a stray ``.NAME.*.tmp`` file, which nothing reads).
:class:`OutputLock` refuses a second command writing into a folder that another
live process is writing into. Light on purpose: no torch, no simulator.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from dribblelab.errors import DribbleError

LOCK_NAME = ".dribble.lock"


def _fsync_folder(folder: Path) -> None:
  """Make a rename in ``folder`` durable (where the platform allows it)."""
  with contextlib.suppress(OSError):
    fd = os.open(folder, os.O_RDONLY)
    try:
      os.fsync(fd)
    finally:
      os.close(fd)


@contextlib.contextmanager
def atomic_output(path: Path) -> Iterator[Path]:
  """Yield a temporary path beside ``path`` for a writer to fill; on a clean exit
  it replaces ``path`` in one rename, on an exception it is removed and ``path``
  is left as it was."""
  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  # The temporary keeps the target's suffix: some writers (matplotlib, imageio)
  # choose the format from it.
  fd, name = tempfile.mkstemp(
    dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}"
  )
  os.close(fd)
  tmp = Path(name)
  try:
    yield tmp
    with open(tmp, "rb+") as f:
      os.fsync(f.fileno())
    os.replace(tmp, path)
  except BaseException:
    tmp.unlink(missing_ok=True)
    raise
  _fsync_folder(path.parent)


def atomic_write_bytes(path: Path, data: bytes) -> None:
  with atomic_output(path) as tmp:
    tmp.write_bytes(data)


def atomic_write_text(path: Path, text: str) -> None:
  atomic_write_bytes(path, text.encode())


def atomic_append_text(path: Path, text: str) -> None:
  """``path``'s content with ``text`` added at its end, written whole: a kill
  leaves the file with or without the addition, never half of it."""
  old = Path(path).read_bytes() if Path(path).is_file() else b""
  atomic_write_bytes(path, old + text.encode())


def _pid_alive(pid: int) -> bool:
  try:
    os.kill(pid, 0)
  except ProcessLookupError:
    return False
  except PermissionError:  # alive, another user's
    return True
  return True


class OutputLock:
  """Hold ``folder``/.dribble.lock (its holder's pid) while a command writes into
  ``folder``; a second command on the same folder refuses while the holder lives.

  A lock left by a process that died (killed, machine stopped) is taken over, so a
  killed evaluation can be resumed into the same folder.
  """

  def __init__(self, folder: Path, what: str) -> None:
    self.path = Path(folder) / LOCK_NAME
    self.what = what

  def __enter__(self) -> OutputLock:
    self.path.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(2):
      try:
        fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
      except FileExistsError:
        holder = self._holder()
        if holder is not None and holder != os.getpid() and _pid_alive(holder):
          raise DribbleError(
            f"{self.what} {self.path.parent}: another dribble process (pid "
            f"{holder}) is writing into it; wait for it to finish or choose "
            "another folder."
          ) from None
        self.path.unlink(missing_ok=True)  # its holder is gone
        continue
      with os.fdopen(fd, "w") as f:
        f.write(f"{os.getpid()}\n")
      return self
    raise DribbleError(
      f"{self.what} {self.path.parent}: could not take its lock file "
      f"{self.path}; remove it if no dribble process is running."
    )

  def _holder(self) -> int | None:
    try:
      return int(self.path.read_text().strip())
    except (OSError, ValueError):
      return None

  def __exit__(self, *exc_info) -> None:
    if self._holder() == os.getpid():
      self.path.unlink(missing_ok=True)
