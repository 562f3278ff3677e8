"""`dribble compare` on hand-built evaluation folders: the paired counts, the
sign test, the verdicts, and the refusals of evaluations that do not pair."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dribblelab.cli import main
from dribblelab.configs import CompareConfig
from dribblelab.errors import DribbleError
from dribblelab.report.compare import compare, pair_conditions

PROTOCOL = {
  "sim": "mujoco",
  "out_of_view": "none",
  "oracle": [],
  "horizon_s": 30.0,
  "success_radius_m": 0.75,
  "num_envs": 50,
}


def _folder(root: Path, name: str, outcomes: dict[str, list[str]], **protocol) -> Path:
  """An eval folder whose condition c has trials (seed 100 + i // 10, trial
  i % 10) ending as ``outcomes[c][i]``; a trial touches the obstacle if it fell."""
  folder = root / name
  folder.mkdir()
  (folder / "protocol.json").write_text(json.dumps({**PROTOCOL, **protocol}))
  lines = []
  for condition, ends in outcomes.items():
    for i, outcome in enumerate(ends):
      record = {
        "condition": condition,
        "seed": 100 + i // 10,
        "trial": i % 10,
        "outcome": outcome,
        "robot_obstacle_contacts": 2 if outcome == "fall" else 0,
      }
      lines.append(json.dumps(record) + "\n")
  (folder / "trials.jsonl").write_text("".join(lines))
  return folder


def test_paired_counts_and_the_exact_sign_test(tmp_path):
  # 100 static trials: both win 80; 9 only the first wins (the second falls),
  # 1 only the second (the first times out); both lose 10.
  first = ["success"] * 80 + ["success"] * 9 + ["timeout"] + ["fall"] * 10
  second = ["success"] * 80 + ["fall"] * 9 + ["success"] + ["fall"] * 10
  a = _folder(tmp_path, "a", {"static": first, "attacker": first[:20]})
  b = _folder(tmp_path, "b", {"static": second, "attacker": second[:20]})
  text = compare(CompareConfig(first=a, second=b, out=tmp_path / "cmp.md"))
  static = next(line for line in text.splitlines() if line.startswith("| static"))
  # SR 89 / 81, FR 10 / 19 (falls touch the obstacle), discordant 9 / 1, and
  # p = 2 * (C(10,0) + C(10,1)) / 2^10 = 22 / 1024. Touched by the second only in
  # the 9 trials it fell in alone: p = 2 / 2^9.
  assert static == (
    "| static | 100 | 89% / 81% | 10% / 19% | 10% / 19% | 9 / 1 | 0.0215 "
    "| first better | 0 / 9 | 0.00391 |"
  )
  attacker = next(line for line in text.splitlines() if line.startswith("| attacker"))
  assert "| 20 |" in attacker and "not ranked" in attacker
  assert (tmp_path / "cmp.md").read_text() == text
  assert "Note" not in text


def test_no_difference_when_the_discordant_trials_split_evenly(tmp_path):
  first = ["success"] * 50 + ["fall"] * 50
  second = ["fall"] * 50 + ["success"] * 50
  rows = pair_conditions(
    {
      ("static", 0, i): {"outcome": o, "robot_obstacle_contacts": 0}
      for i, o in enumerate(first)
    },
    {
      ("static", 0, i): {"outcome": o, "robot_obstacle_contacts": 0}
      for i, o in enumerate(second)
    },
  )
  (row,) = rows
  assert (row.only_first, row.only_second) == (50, 50)
  assert row.p_value == pytest.approx(1.0)
  assert row.verdict == "no difference shown"


def test_evaluations_that_do_not_pair_are_refused(tmp_path):
  ends = {"static": ["success"] * 10}
  a = _folder(tmp_path, "a", ends)
  other_mode = _folder(tmp_path, "mode", ends, out_of_view="ball")
  other_batch = _folder(tmp_path, "batch", ends, num_envs=25)
  with pytest.raises(DribbleError, match="out_of_view"):
    compare(CompareConfig(first=a, second=other_mode))
  with pytest.raises(DribbleError, match="num-envs"):
    compare(CompareConfig(first=a, second=other_batch))
  other_seeds = _folder(tmp_path, "seeds", {"attacker": ["success"] * 10})
  with pytest.raises(DribbleError, match="share no trial"):
    compare(CompareConfig(first=a, second=other_seeds))


def test_an_unrecorded_batch_size_is_said(tmp_path):
  ends = {"static": ["success"] * 10}
  a = _folder(tmp_path, "a", ends)
  old = _folder(tmp_path, "old", ends, num_envs=None)
  assert "not recorded" in compare(CompareConfig(first=a, second=old))


def test_a_folder_from_before_the_oracle_key_pairs_as_without_oracle(tmp_path):
  ends = {"static": ["success"] * 10}
  a = _folder(tmp_path, "a", ends)
  older = _folder(tmp_path, "older", ends)
  protocol = json.loads((older / "protocol.json").read_text())
  del protocol["oracle"]
  (older / "protocol.json").write_text(json.dumps(protocol))
  assert "| static | 10 |" in compare(CompareConfig(first=a, second=older))
  oracle = _folder(tmp_path, "oracle", ends, oracle=["ball_pos"])
  with pytest.raises(DribbleError, match="oracle"):
    compare(CompareConfig(first=older, second=oracle))


def test_the_command_exits_2_on_a_folder_that_is_no_evaluation(tmp_path, capsys):
  a = _folder(tmp_path, "a", {"static": ["success"] * 10})
  empty = tmp_path / "empty"
  empty.mkdir()
  assert main(["compare", str(a), str(empty)]) == 2
  assert "no protocol.json" in capsys.readouterr().err
  assert main(["compare", str(a), str(a)]) == 0
