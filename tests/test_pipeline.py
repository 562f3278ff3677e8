"""The pipeline's evaluation: the paper's protocol first, depth only beside it."""

from __future__ import annotations

import json

import pytest
from test_report import _record

from dribblelab import pipeline
from dribblelab.configs import EvalConfig
from dribblelab.errors import DribbleError


def test_pipeline_reports_the_papers_protocol_with_a_strict_row(tmp_path, monkeypatch):
  calls: list[EvalConfig] = []

  def fake_evaluate(cfg: EvalConfig):
    calls.append(cfg)
    assert cfg.out is not None
    cfg.out.mkdir(parents=True)
    outcome = "success" if cfg.out_of_view == "ground-truth" else "fall"
    record = _record("no_obstacle", outcome, time=9.0 if outcome == "success" else None)
    (cfg.out / "trials.jsonl").write_text(json.dumps(record) + "\n")
    protocol = {"out_of_view": cfg.out_of_view, "checkpoint_sha256": "same"}
    (cfg.out / "protocol.json").write_text(json.dumps(protocol))
    return cfg.out

  monkeypatch.setattr(pipeline, "curriculum", lambda cfg: [])
  monkeypatch.setattr(pipeline, "distill", lambda cfg: None)
  monkeypatch.setattr(pipeline, "evaluate", fake_evaluate)
  run = tmp_path / "run"
  out = pipeline.run_pipeline(run, "smoke", "cpu", None, None, sim="mujoco")
  assert [(c.out_of_view, c.out) for c in calls] == [
    ("ground-truth", run / "eval"),
    ("none", run / "eval_strict"),
  ]
  assert out == run / "eval"
  table = (out / "table1_main.md").read_text()
  assert "`ground-truth`" in table and "ours, strict (n=1)" in table
  rows = [line for line in table.splitlines() if line.startswith("| No obstacles")]
  assert [r.split("|")[2].strip() for r in rows] == [
    "ours (n=1)",
    "ours, strict (n=1)",
    "paper (n=50)",
  ]


def test_pipeline_refuses_a_preset_phase_2_lacks_before_training(tmp_path, monkeypatch):
  trained = []
  monkeypatch.setattr(pipeline, "curriculum", trained.append)
  with pytest.raises(DribbleError, match="no --preset cpu"):
    pipeline.run_pipeline(tmp_path / "run", "cpu", "cpu", None, None, sim="mujoco")
  assert not trained
