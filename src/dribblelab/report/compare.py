"""`dribble compare`: two evaluations ranked on paired trials.

Two policies meet the same scenes (condition, seed, trial), so their outcomes can
be paired: a trial that only one of them wins says something about the two, a
trial both win or both lose says nothing. The test is the exact two-sided sign
test on those discordant trials (McNemar's exact test). Pure Python and scipy: it
reads records, it runs no simulator.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from scipy.stats import binomtest

from dribblelab.configs import CompareConfig
from dribblelab.errors import DribbleError
from dribblelab.eval.records import TrialRecord, read_records
from dribblelab.files import atomic_write_text
from dribblelab.spec import CONDITIONS, IDENTITY_DEFAULTS

MIN_PAIRED_TRIALS = 100
"""Fewer paired trials per condition than this do not rank two policies: attacker
outcomes flip between two modes of one policy in about half of the scenes."""
SIGNIFICANCE = 0.05
SAME_PROTOCOL_KEYS = ("sim", "out_of_view", "oracle", "horizon_s", "success_radius_m")
"""What two evaluations must share to be compared at all."""

RECORD_KEYS = ("condition", "seed", "trial", "outcome", "robot_obstacle_contacts")
"""What the comparison reads of each trial."""

TrialKey = tuple[str, int, int]


@dataclass(frozen=True)
class PairedCondition:
  """One condition's paired trials: each pair is (first, second)."""

  condition: str
  paired: int
  successes: tuple[int, int]
  falls: tuple[int, int]
  contacts: tuple[int, int]
  """Trials with any robot-obstacle contact."""
  only_first: int
  """Trials the first policy won and the second did not."""
  only_second: int
  touched_only_first: int = 0
  """Trials where the first policy touched the obstacle and the second did not."""
  touched_only_second: int = 0

  @property
  def p_value(self) -> float:
    """Exact two-sided sign test of the trials only one policy won."""
    return sign_test(self.only_first, self.only_second)

  @property
  def contact_p_value(self) -> float:
    """Exact two-sided sign test of the trials only one policy touched the
    obstacle in."""
    return sign_test(self.touched_only_first, self.touched_only_second)

  @property
  def verdict(self) -> str:
    if self.paired < MIN_PAIRED_TRIALS:
      return f"not ranked: fewer than {MIN_PAIRED_TRIALS} paired trials"
    if self.p_value >= SIGNIFICANCE:
      return "no difference shown"
    return "first better" if self.only_first > self.only_second else "second better"


def sign_test(first: int, second: int) -> float:
  """Exact two-sided sign test of discordant pairs counted ``first`` and
  ``second`` ways (1.0 with none)."""
  if first + second == 0:
    return 1.0
  return float(binomtest(first, first + second, 0.5).pvalue)


def _protocol(folder: Path) -> dict[str, Any]:
  path = folder / "protocol.json"
  if not path.is_file():
    raise DribbleError(
      f"'{folder}' has no protocol.json: give a folder written by `dribble eval`."
    )
  try:
    return json.loads(path.read_text())
  except json.JSONDecodeError as exc:
    raise DribbleError(f"'{path}' is not valid JSON ({exc}).") from exc


def _records(folder: Path) -> dict[TrialKey, TrialRecord]:
  records = read_records(folder / "trials.jsonl")
  if not records:
    raise DribbleError(
      f"'{folder}' holds no trials: run `dribble eval --out {folder}` first."
    )
  for number, record in enumerate(records, start=1):
    missing = [key for key in RECORD_KEYS if key not in record]
    if missing:
      raise DribbleError(
        f"'{folder / 'trials.jsonl'}' record {number} lacks {', '.join(missing)}: "
        "give records written by `dribble eval`."
      )
  return {(r["condition"], r["seed"], r["trial"]): r for r in records}


def check_comparable(first: dict[str, Any], second: dict[str, Any]) -> list[str]:
  """Raise :class:`DribbleError` where two ``protocol.json`` differ in what makes
  their outcomes comparable; returns notes on what cannot be checked."""
  for key in SAME_PROTOCOL_KEYS:
    a, b = (p.get(key, IDENTITY_DEFAULTS.get(key)) for p in (first, second))
    if a != b:
      raise DribbleError(
        f"the two evaluations differ in {key} ({a!r} against {b!r}): compare "
        "evaluations of one protocol."
      )
  batch = first.get("num_envs"), second.get("num_envs")
  if None in batch:
    return [
      "the batch size (--num-envs) is not recorded in one of the folders (written "
      "before it was): outcomes depend on it, so make sure both ran at the same."
    ]
  if batch[0] != batch[1]:
    raise DribbleError(
      f"the two evaluations ran {batch[0]} and {batch[1]} trials per batch "
      "(--num-envs): outcomes depend on it, so evaluate both at the same."
    )
  return []


def pair_conditions(
  first: dict[TrialKey, TrialRecord], second: dict[TrialKey, TrialRecord]
) -> list[PairedCondition]:
  """Every condition with trials in both, on the trials both ran."""
  shared = first.keys() & second.keys()
  out = []
  for condition in CONDITIONS:
    keys = sorted(k for k in shared if k[0] == condition)
    if not keys:
      continue
    pairs = [(first[k], second[k]) for k in keys]

    def count(test, pairs=pairs) -> tuple[int, int]:
      return sum(test(a) for a, _ in pairs), sum(test(b) for _, b in pairs)

    won = [(a["outcome"] == "success", b["outcome"] == "success") for a, b in pairs]
    touched = [
      (a["robot_obstacle_contacts"] > 0, b["robot_obstacle_contacts"] > 0)
      for a, b in pairs
    ]
    only_first, only_second = _discordant(won)
    touched_only_first, touched_only_second = _discordant(touched)
    out.append(
      PairedCondition(
        condition=condition,
        paired=len(keys),
        successes=count(lambda r: r["outcome"] == "success"),
        falls=count(lambda r: r["outcome"] == "fall"),
        contacts=count(lambda r: r["robot_obstacle_contacts"] > 0),
        only_first=only_first,
        only_second=only_second,
        touched_only_first=touched_only_first,
        touched_only_second=touched_only_second,
      )
    )
  return out


def _discordant(flags: list[tuple[bool, bool]]) -> tuple[int, int]:
  """How many pairs hold only for the first, and only for the second."""
  return sum(a and not b for a, b in flags), sum(b and not a for a, b in flags)


def _percent(count: int, total: int) -> str:
  return f"{100.0 * count / total:.0f}%"


def compare_table(rows: list[PairedCondition]) -> str:
  """The markdown table of :func:`pair_conditions`' rows."""
  lines = [
    "| condition | paired trials | SR first / second | FR first / second "
    "| contact first / second | won by first only / second only | sign test p "
    "| verdict | touched by first only / second only | contact sign test p |",
    "|:--|--:|:--|:--|:--|:--|--:|:--|:--|--:|",
  ]
  for row in rows:
    n = row.paired
    has_obstacle = row.condition != "no_obstacle"
    contact = " / ".join(_percent(c, n) for c in row.contacts) if has_obstacle else "-"
    touched = (
      f"{row.touched_only_first} / {row.touched_only_second} | "
      f"{row.contact_p_value:.3g}"
      if has_obstacle
      else "- | -"
    )
    lines.append(
      f"| {row.condition} | {n} | "
      f"{' / '.join(_percent(c, n) for c in row.successes)} | "
      f"{' / '.join(_percent(c, n) for c in row.falls)} | {contact} | "
      f"{row.only_first} / {row.only_second} | {row.p_value:.3g} | {row.verdict} "
      f"| {touched} |"
    )
  return "\n".join(lines) + "\n"


def compare(cfg: CompareConfig) -> str:
  """The comparison as markdown (also written to ``cfg.out`` if given)."""
  notes = check_comparable(_protocol(cfg.first), _protocol(cfg.second))
  first, second = _records(cfg.first), _records(cfg.second)
  rows = pair_conditions(first, second)
  if not rows:
    raise DribbleError(
      f"'{cfg.first}' and '{cfg.second}' share no trial (condition, seed, trial): "
      "evaluate both on the same --first-seed, --seeds and --trials."
    )
  unpaired = len(first.keys() ^ second.keys())
  if unpaired:
    notes.append(f"{unpaired} trials ran in only one of the two and are left out.")
  text = f"first: {cfg.first}\nsecond: {cfg.second}\n\n" + compare_table(rows)
  text += "".join(f"\nNote: {note}\n" for note in notes)
  if cfg.out is not None:
    atomic_write_text(cfg.out, text)
  return text
