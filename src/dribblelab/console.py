"""What a run prints: one line per step of progress, the rest into the run's log.

mjlab prints its manager tables (and Warp its banner) at every env build: about 180
lines per env, repeated for each condition of an evaluation and each stage of a
curriculum. A quiet run keeps them, once per build, in a log file beside its
results, where they still say exactly what was built.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterator
from pathlib import Path

LOG_NAME = "train.log"
"""Within a stage's (or phase 2's) folder: the env's manager tables and the full
per-iteration blocks a quiet run keeps off the console."""
EVAL_LOG_NAME = "env.log"
"""Within an evaluation folder: the manager tables of its env builds."""
PROGRESS_EVERY = 10
"""Iterations between the one-line progress reports of a quiet training run."""


@contextlib.contextmanager
def captured_stdout(verbose: bool) -> Iterator[io.StringIO]:
  """Within the block, stdout goes to the yielded buffer, unless ``verbose``
  (then it is printed and the buffer stays empty)."""
  buffer = io.StringIO()
  if verbose:
    yield buffer
    return
  with contextlib.redirect_stdout(buffer):
    yield buffer


def append_log(path: Path, text: str) -> None:
  """Append ``text`` to the log at ``path`` (made with its folder if need be)."""
  if not text:
    return
  path.parent.mkdir(parents=True, exist_ok=True)
  with path.open("a") as file:
    file.write(text)
