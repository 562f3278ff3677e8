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
import fcntl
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
  # mkstemp makes the file 0600; the target gets the mode a plain open() would
  # give it (0666 less the umask), or keeps its own.
  mode = path.stat().st_mode & 0o777 if path.exists() else 0o666 & ~_umask()
  os.chmod(tmp, mode)
  try:
    yield tmp
    with open(tmp, "rb+") as f:
      os.fsync(f.fileno())
    os.replace(tmp, path)
  except BaseException:
    tmp.unlink(missing_ok=True)
    raise
  _fsync_folder(path.parent)


def _umask() -> int:
  mask = os.umask(0)
  os.umask(mask)
  return mask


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


class OutputLock:
  """Hold an exclusive lock on ``folder``/.dribble.lock while a command writes into
  ``folder``; a second command on the same folder refuses while the holder lives.

  The lock is the kernel's (``flock``) on a file that stays in place: it is
  released when its holder exits, however it exits (killed, machine stopped), so
  a killed evaluation can be resumed into the same folder, and no two processes
  can both believe they hold it. The file holds the holder's pid, for the message.
  """

  def __init__(self, folder: Path, what: str) -> None:
    self.path = Path(folder) / LOCK_NAME
    self.what = what
    self.fd: int | None = None

  def __enter__(self) -> OutputLock:
    self.path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(self.path, os.O_CREAT | os.O_RDWR, 0o644)
    try:
      fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
      holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
      os.close(fd)
      raise DribbleError(
        f"{self.what} {self.path.parent}: another dribble process (pid {holder}) "
        "is writing into it; wait for it to finish or choose another folder."
      ) from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    self.fd = fd
    return self

  def __exit__(self, *exc_info) -> None:
    if self.fd is not None:
      os.ftruncate(self.fd, 0)
      fcntl.flock(self.fd, fcntl.LOCK_UN)
      os.close(self.fd)
      self.fd = None
