"""The pipeline's evaluation: the paper's protocol first, depth only beside it."""

from __future__ import annotations

import json
from typing import get_args

from test_report import _record

from dribblelab import pipeline
from dribblelab.configs import EvalConfig, PipelineConfig, PresetName
from dribblelab.train.distill import DISTILL_PRESETS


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
  out = pipeline.run_pipeline(
    PipelineConfig(run_dir=run, preset="smoke", device="cpu", sim="mujoco")
  )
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


def test_every_phase_1_preset_has_a_phase_2_preset():
  # The pipeline passes its preset to both phases.
  assert set(get_args(PresetName)) - {"auto"} == set(DISTILL_PRESETS)
