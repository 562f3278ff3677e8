"""Tables, plots and the report builder, on small hand-built evaluation outputs."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dribblelab.eval.records import Outcome, TrialRecord, VelocitySums
from dribblelab.report.metrics import summarize
from dribblelab.report.report import (
  build_report,
  format_value,
  load_trials,
  plot_ablation_heatmap,
  plot_outcomes,
  plot_trajectories,
  write_ablation_table,
  write_tables,
)
from dribblelab.spec import SEGMENTS

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _record(
  condition: str, outcome: Outcome, time: float | None = None, trial: int = 0
) -> TrialRecord:
  """A finished trial with small, easily checked sums."""
  present = condition != "no_obstacle"
  segment: VelocitySums = {
    "e_vec_sum": 3.0,
    "e_spd_sum": 1.5,
    "n": 10,
    "e_ang_sum": 50.0,
    "n_ang": 5,
  }
  return {
    "condition": condition,
    "seed": 0,
    "trial": trial,
    "outcome": outcome,
    "episode_time_s": time if time is not None else 30.0,
    "time_to_target_s": time,
    "obstacle_present": present,
    "robot_obstacle_contacts": 1 if present else 0,
    "ball_obstacle_contacts": 0,
    "min_ball_obstacle_clearance_m": 0.5 if present else None,
    "velocity": {s: segment.copy() for s in SEGMENTS},
    "perception": {
      "e_ball_pos_sum": 0.7,
      "e_ball_vel_sum": 1.4,
      "n_in_view": 7,
      "e_obs_pos_sum": 2.0 if present else 0.0,
      "e_obs_vel_sum": 0.5 if present else 0.0,
      "n_obs_in_view": 5 if present else 0,
      "n_steps": 10,
    },
  }


def _records() -> list[TrialRecord]:
  """Two no-obstacle successes and a static success, fall and timeout."""
  return [
    _record("no_obstacle", "success", time=9.0, trial=0),
    _record("no_obstacle", "success", time=11.0, trial=1),
    _record("static", "success", time=12.5, trial=0),
    _record("static", "fall", trial=1),
    _record("static", "timeout", trial=2),
  ]


def _summaries() -> dict[str, dict[str, Any]]:
  """The records' summaries keyed by condition."""
  records = _records()
  return {
    c: summarize([r for r in records if r["condition"] == c])
    for c in ("no_obstacle", "static")
  }


def _csv_rows(path: Path) -> list[dict[str, str]]:
  """A CSV file's rows as dicts."""
  with path.open(newline="") as f:
    return list(csv.DictReader(f))


def _write_npz(path: Path, with_obstacle: bool, outcome: str) -> Path:
  """A short straight trajectory file in the evaluator's format."""
  t = np.linspace(0.0, 1.0, 20)[:, None]
  obstacle = np.hstack([1.5 + 0 * t, 0.2 + 0 * t])
  if not with_obstacle:
    obstacle = np.full_like(obstacle, np.nan)
  np.savez(
    path,
    robot_xy=np.hstack([3.0 * t - 0.4, 0 * t]),
    ball_xy=np.hstack([3.0 * t, 0 * t]),
    obstacle_xy=obstacle,
    target_xy=np.array([3.5, 0.0]),
    outcome=np.array(outcome),
  )
  return path


def test_format_value() -> None:
  assert format_value(None) == "--"
  assert format_value(float("nan")) == "--"
  assert format_value(1.2345) == "1.23"
  assert format_value(96, digits=0) == "96"
  assert format_value(0.5, digits=1) == "0.5"


def test_write_tables_holds_ours_and_the_papers(tmp_path: Path) -> None:
  paths = write_tables(_summaries(), tmp_path, out_of_view="ground-truth")
  names = sorted(p.name for p in paths)
  assert names == sorted(
    f"table{i}_{t}.{ext}"
    for i, t in ((1, "main"), (2, "velocity"), (3, "perception"))
    for ext in ("md", "tex", "csv")
  )
  assert all(p.is_file() for p in paths)

  main_md = (tmp_path / "table1_main.md").read_text()
  assert "`ground-truth`" in main_md
  assert "Static obstacle" in main_md and "No obstacles" in main_md
  assert "33.33" in main_md  # our static SR: 1 of 3
  assert "96.00" in main_md and "13.29" in main_md  # the paper's static row
  assert "Ball attacker" not in main_md  # not evaluated here

  main_tex = (tmp_path / "table1_main.tex").read_text()
  assert "\\toprule" in main_tex and "\\bottomrule" in main_tex
  assert "[\\%]" in main_tex and "[\\#/trial]" in main_tex
  assert "33.33" in main_tex and "96.00" in main_tex

  rows = _csv_rows(tmp_path / "table1_main.csv")
  by_key = {(r["condition"], r["source"]): r for r in rows}
  assert float(by_key[("static", "ours")]["SR"]) == pytest.approx(100 / 3)
  assert float(by_key[("static", "ours")]["T2T_C"]) == pytest.approx(72.5 / 3)
  assert float(by_key[("static", "paper")]["SR"]) == pytest.approx(96.0)
  assert by_key[("no_obstacle", "ours")]["RCR"] == ""  # "--": no obstacle
  assert by_key[("no_obstacle", "paper")]["MBC"] == ""


def test_velocity_table_segments_follow_the_paper(tmp_path: Path) -> None:
  write_tables(_summaries(), tmp_path, out_of_view="none")
  rows = _csv_rows(tmp_path / "table2_velocity.csv")
  segments = {(r["condition"], r["segment"]) for r in rows}
  assert segments == {
    ("no_obstacle", "all"),
    ("static", "unblocked"),
    ("static", "blocked"),
  }
  ours = [r for r in rows if r["source"] == "ours"]
  assert all(float(r["e_vec"]) == pytest.approx(0.3) for r in ours)
  assert all(float(r["e_ang"]) == pytest.approx(10.0) for r in ours)
  md = (tmp_path / "table2_velocity.md").read_text()
  assert "`none`" in md
  assert "All timesteps" in md and "28.39" in md and "33.96" in md


def test_perception_table(tmp_path: Path) -> None:
  write_tables(_summaries(), tmp_path, out_of_view="ground-truth")
  rows = _csv_rows(tmp_path / "table3_perception.csv")
  by_key = {(r["condition"], r["source"]): r for r in rows}
  assert float(by_key[("static", "ours")]["e_obs_pos"]) == pytest.approx(0.4)
  assert float(by_key[("static", "ours")]["c_fov"]) == pytest.approx(70.0)
  assert by_key[("no_obstacle", "ours")]["e_obs_pos"] == ""
  assert float(by_key[("static", "paper")]["c_fov"]) == pytest.approx(76.74)
  assert "75.43" in (tmp_path / "table3_perception.md").read_text()


def test_write_tables_rejects_unknown_out_of_view(tmp_path: Path) -> None:
  with pytest.raises(ValueError, match="out-of-view"):
    write_tables(_summaries(), tmp_path, out_of_view="ground_truth")


def test_strict_rows_sit_between_ours_and_the_papers(tmp_path: Path) -> None:
  strict = _summaries()
  strict["static"] = summarize(
    [_record("static", "fall", trial=t) for t in range(4)]  # SR 0 of 4
  )
  write_tables(_summaries(), tmp_path, out_of_view="ground-truth", strict=strict)
  for stem in ("table1_main", "table3_perception"):
    rows = _csv_rows(tmp_path / f"{stem}.csv")
    static = [(r["source"], r["n_trials"]) for r in rows if r["condition"] == "static"]
    assert static == [("ours", "3"), ("ours_strict", "4"), ("paper", "50")], stem
  by_key = {
    (r["condition"], r["source"]): r for r in _csv_rows(tmp_path / "table1_main.csv")
  }
  assert float(by_key[("static", "ours")]["SR"]) == pytest.approx(100 / 3)
  assert float(by_key[("static", "ours_strict")]["SR"]) == pytest.approx(0.0)
  velocity = _csv_rows(tmp_path / "table2_velocity.csv")
  assert [r["source"] for r in velocity if r["segment"] == "blocked"] == [
    "ours",
    "ours_strict",
    "paper",
  ]
  md = (tmp_path / "table1_main.md").read_text()
  assert "ours, strict (n=4)" in md
  assert "`ground-truth`" in md and "`none`" in md and "paper's protocol" in md


def test_build_report_adds_the_strict_evaluation(tmp_path: Path) -> None:
  main = _eval_dir(tmp_path / "main")
  strict = tmp_path / "strict"
  strict.mkdir()
  (strict / "trials.jsonl").write_text(json.dumps(_record("static", "fall")) + "\n")
  (strict / "protocol.json").write_text(json.dumps({"out_of_view": "none"}))
  names = {p.name for p in build_report(main, strict_dir=strict)}
  assert "summary_strict.json" in names
  rows = _csv_rows(main / "table1_main.csv")
  assert ("static", "ours_strict") in {(r["condition"], r["source"]) for r in rows}
  (strict / "protocol.json").write_text(json.dumps({"out_of_view": "ground-truth"}))
  with pytest.raises(ValueError, match="--out-of-view none"):
    build_report(main, strict_dir=strict)


def test_ablation_table(tmp_path: Path) -> None:
  # String stage keys, as they come back from JSON.
  rates = {"1": {"no_obstacle": 80.0, "static": 12.0, "attacker": None}}
  paths = write_ablation_table(rates, tmp_path)
  assert sorted(p.suffix for p in paths) == [".csv", ".md", ".tex"]
  md = (tmp_path / "table4_curriculum.md").read_text()
  assert "12.0" in md and "80.0" in md  # ours
  assert "68.0" in md and "88.0" in md  # the paper's stages 2 and 3
  rows = _csv_rows(tmp_path / "table4_curriculum.csv")
  by_key = {(r["condition"], r["source"]): r for r in rows}
  assert float(by_key[("static", "ours")]["stage_1"]) == pytest.approx(12.0)
  assert by_key[("static", "ours")]["stage_2"] == ""  # not evaluated
  assert by_key[("attacker", "ours")]["stage_1"] == ""
  assert float(by_key[("attacker", "paper")]["stage_3"]) == pytest.approx(46.0)
  assert "\\toprule" in (tmp_path / "table4_curriculum.tex").read_text()


def test_plots_write_pngs(tmp_path: Path) -> None:
  records = _records()
  groups = {
    c: [r for r in records if r["condition"] == c] for c in ("static", "no_obstacle")
  }
  rates = {1: {"no_obstacle": 100.0, "static": 20.0, "attacker": 0.0}}
  npz = [
    _write_npz(tmp_path / "a.npz", with_obstacle=True, outcome="success"),
    _write_npz(tmp_path / "b.npz", with_obstacle=False, outcome="fall"),
  ]
  for path in (
    plot_outcomes(groups, tmp_path / "outcomes.png"),
    plot_ablation_heatmap(rates, tmp_path / "ablation.png"),
    plot_trajectories(npz, tmp_path / "traj.png"),
  ):
    assert path.read_bytes()[:8] == PNG_MAGIC


def test_plot_trajectories_needs_files(tmp_path: Path) -> None:
  with pytest.raises(ValueError, match="npz"):
    plot_trajectories([], tmp_path / "traj.png")


def _eval_dir(tmp_path: Path) -> Path:
  """An evaluation directory with a blank line and a torn last record."""
  tmp_path.mkdir(parents=True, exist_ok=True)
  lines = [json.dumps(r) for r in _records()]
  lines.insert(2, "")
  text = "\n".join(lines) + '\n{"condition": "static", "outco'
  (tmp_path / "trials.jsonl").write_text(text)
  (tmp_path / "protocol.json").write_text(json.dumps({"out_of_view": "ground-truth"}))
  (tmp_path / "trajectories").mkdir()
  _write_npz(tmp_path / "trajectories" / "static_s0_t0.npz", True, "success")
  return tmp_path


def test_build_report(tmp_path: Path) -> None:
  written = build_report(_eval_dir(tmp_path))
  assert all(p.is_file() for p in written)
  names = {p.name for p in written}
  assert {"summary.json", "outcomes.png", "trajectories.png"} <= names
  assert {"table1_main.md", "table2_velocity.tex", "table3_perception.csv"} <= names
  summary = json.loads((tmp_path / "summary.json").read_text())
  assert list(summary) == ["no_obstacle", "static"]
  assert summary["static"]["n_trials"] == 3  # the torn line is not a trial
  assert summary["no_obstacle"]["T2T"] == pytest.approx(10.0)
  assert (tmp_path / "trajectories.png").read_bytes()[:8] == PNG_MAGIC
  assert "`ground-truth`" in (tmp_path / "table1_main.md").read_text()


def test_a_privileged_policy_s_tables_say_the_out_of_view_mode_does_not_apply(
  tmp_path: Path,
) -> None:
  eval_dir = _eval_dir(tmp_path)
  protocol = {"out_of_view": "ground-truth", "policy": "privileged"}
  (eval_dir / "protocol.json").write_text(json.dumps(protocol))
  build_report(eval_dir)
  table = (eval_dir / "table1_main.md").read_text()
  assert "`not-applicable`: does not apply: this policy has no visual module" in table
  assert "visual module's estimate" not in table


def test_build_report_without_trajectories(tmp_path: Path) -> None:
  eval_dir = _eval_dir(tmp_path)
  (eval_dir / "trajectories" / "static_s0_t0.npz").unlink()
  names = {p.name for p in build_report(eval_dir)}
  assert "outcomes.png" in names and "trajectories.png" not in names


def test_build_report_missing_trials(tmp_path: Path) -> None:
  (tmp_path / "protocol.json").write_text(json.dumps({"out_of_view": "none"}))
  with pytest.raises(FileNotFoundError, match="trials.jsonl.*dribble eval"):
    build_report(tmp_path)


def test_build_report_missing_protocol(tmp_path: Path) -> None:
  (tmp_path / "trials.jsonl").write_text(json.dumps(_records()[0]) + "\n")
  with pytest.raises(FileNotFoundError, match="protocol.json"):
    build_report(tmp_path)


def test_load_trials_rejects_a_broken_middle_line(tmp_path: Path) -> None:
  path = tmp_path / "trials.jsonl"
  path.write_text('{"condition": "st\n' + json.dumps(_records()[0]) + "\n")
  with pytest.raises(ValueError, match=":1:"):
    load_trials(path)


def test_an_oracle_evaluation_says_so_in_every_table(tmp_path: Path) -> None:
  write_tables(_summaries(), tmp_path, "ground-truth", oracle=("ball_pos", "ball_vel"))
  for stem in ("table1_main", "table2_velocity", "table3_perception"):
    md = (tmp_path / f"{stem}.md").read_text()
    assert "not the paper's protocol" in md and "true ball_pos, ball_vel" in md
  write_tables(_summaries(), tmp_path / "control", "ground-truth", oracle=("none",))
  md = (tmp_path / "control" / "table1_main.md").read_text()
  assert "the control of `--oracle`" in md and "No term was true" in md
  write_tables(_summaries(), tmp_path / "plain", "ground-truth")
  assert "oracle" not in (tmp_path / "plain" / "table1_main.md").read_text()
