"""``trials.jsonl``: one JSON object per finished trial, appended as trials end.

The record's one schema (:class:`TrialRecord`) lives here, shared by the writer
(:mod:`dribblelab.eval.trials`), the readers (the metrics and the report) and the
tests. Pure Python: the report reads records without torch or a simulator.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal, NotRequired, TypedDict, get_args

from dribblelab.errors import BadRecordsError
from dribblelab.files import atomic_append_text, atomic_write_bytes
from dribblelab.spec import SEGMENTS

Outcome = Literal["success", "fall", "ball_lost", "timeout"]
OUTCOMES: tuple[Outcome, ...] = get_args(Outcome)
"""Every way a trial can end."""


class VelocitySums(TypedDict):
  """One segment's ball-velocity errors, summed over its steps: the metrics pool
  sums and counts over trials, so long trials weigh by their length."""

  e_vec_sum: float
  e_spd_sum: float
  n: int
  e_ang_sum: float
  n_ang: int
  """The angular error is undefined while the ball stands: its own step count."""


class PerceptionSums(TypedDict):
  """The policy's estimation errors, summed over the steps with the ball in view."""

  e_ball_pos_sum: float
  e_ball_vel_sum: float
  n_in_view: int
  n_estimated: NotRequired[int]
  """Steps with estimates (0 for the privileged policy). Older records lack it,
  and the metrics then fall back to ``n_in_view``; so for ``n_obs_estimated``."""
  e_obs_pos_sum: float
  e_obs_vel_sum: float
  n_obs_in_view: int
  n_obs_estimated: NotRequired[int]
  n_steps: int


class TrialRecord(TypedDict):
  """One finished trial, as one line of ``trials.jsonl``."""

  condition: str
  seed: int
  trial: int
  outcome: Outcome
  episode_time_s: float
  time_to_target_s: float | None
  """The episode time of a success; None otherwise."""
  obstacle_present: bool
  robot_obstacle_contacts: int
  ball_obstacle_contacts: int
  """Contacts are counted as they begin, not per step of touching."""
  min_ball_obstacle_clearance_m: float | None
  """None when the trial had no obstacle."""
  velocity: dict[str, VelocitySums]
  """Keyed by :data:`~dribblelab.spec.SEGMENTS`."""
  perception: PerceptionSums


def empty_velocity() -> dict[str, VelocitySums]:
  """Zeroed sums for every segment, as a trial starts."""
  return {
    s: {"e_vec_sum": 0.0, "e_spd_sum": 0.0, "n": 0, "e_ang_sum": 0.0, "n_ang": 0}
    for s in SEGMENTS
  }


def empty_perception() -> PerceptionSums:
  """Zeroed perception sums, as a trial starts."""
  return {
    "e_ball_pos_sum": 0.0,
    "e_ball_vel_sum": 0.0,
    "n_in_view": 0,
    "n_estimated": 0,
    "e_obs_pos_sum": 0.0,
    "e_obs_vel_sum": 0.0,
    "n_obs_in_view": 0,
    "n_obs_estimated": 0,
    "n_steps": 0,
  }


def read_records(path: Path, repair: bool = False) -> list[TrialRecord]:
  """The records of ``path`` (none if it does not exist).

  A torn last line (a run killed mid-write) is skipped; with ``repair`` it is cut
  off the file, and a missing final newline is added, so that the next append
  starts a line of its own. An unreadable line elsewhere raises BadRecordsError.
  """
  if not path.is_file():
    return []
  raw = path.read_bytes()
  lines = raw.split(b"\n")
  records: list[TrialRecord] = []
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
      atomic_write_bytes(path, good)
  return records


def append_record(path: Path, record: TrialRecord) -> None:
  """Append one record and make it durable before returning; the file is written
  whole (:func:`atomic_append_text`), so a kill leaves it with or without the
  record, never with half of it."""
  atomic_append_text(path, json.dumps(record) + "\n")
