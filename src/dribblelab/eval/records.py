"""``trials.jsonl``: one JSON object per finished trial, appended as trials end.

Pure Python, shared by the protocol (which appends and repairs) and the report
(which only reads)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from dribblelab.errors import BadRecordsError


def read_records(path: Path, repair: bool = False) -> list[dict[str, Any]]:
  """The records of ``path`` (none if it does not exist).

  A torn last line (a run killed mid-write) is skipped; with ``repair`` it is cut
  off the file, and a missing final newline is added, so that the next append
  starts a line of its own. An unreadable line elsewhere raises BadRecordsError.
  """
  if not path.is_file():
    return []
  raw = path.read_bytes()
  lines = raw.split(b"\n")
  records: list[dict[str, Any]] = []
  good_bytes = 0
  for number, line in enumerate(lines, start=1):
    if line.strip():
      try:
        records.append(json.loads(line))
      except json.JSONDecodeError as error:
        if any(rest.strip() for rest in lines[number:]):
          raise BadRecordsError(
            f"{path}:{number}: not a JSON record ({error}); repair or remove the file"
          ) from error
        break
    good_bytes += len(line) + 1
  if repair:
    good = raw[: min(good_bytes, len(raw))]
    if good and not good.endswith(b"\n"):
      good += b"\n"
    if good != raw:
      path.write_bytes(good)
  return records


def append_record(path: Path, record: dict[str, Any]) -> None:
  """Append one record and make it durable before returning."""
  with path.open("a") as f:
    f.write(json.dumps(record) + "\n")
    f.flush()
    os.fsync(f.fileno())
