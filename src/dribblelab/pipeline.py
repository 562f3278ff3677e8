"""The whole pipeline in one command: stages 0-3, phase 2, evaluation, report."""

from __future__ import annotations

from pathlib import Path

from dribblelab.checkpoints import FINAL_NAME, interval_checkpoints
from dribblelab.configs import DistillConfig, EvalConfig, PipelineConfig
from dribblelab.device import resolve_device
from dribblelab.eval.protocol import evaluate
from dribblelab.report.report import build_report
from dribblelab.train.distill import PHASE2_DIR, distill
from dribblelab.train.phase1 import (
  TrainConfig,
  curriculum,
  default_run_dir,
  resolve_preset,
)

SMOKE_EVAL = (1, 2)
"""(seeds, trials) at the smoke preset: one trial per env is enough to run every
piece; the paper's 5 x 10 is the default at paper scale."""
EVAL_DIR = "eval"
"""The main evaluation: the paper's protocol (true ball position while out of view)."""
STRICT_EVAL_DIR = "eval_strict"
"""The same policy with depth only at every step: the report's "ours, strict" rows."""


def run_pipeline(cfg: PipelineConfig) -> Path:
  """Returns the main evaluation folder of the deployable policy, which holds the
  report: the paper's protocol, with the depth-only evaluation as stricter rows."""
  run_dir = cfg.run_dir or default_run_dir()
  device = resolve_device(cfg.device)
  preset = resolve_preset(cfg.preset, device)
  seeds, trials, sim = cfg.seeds, cfg.trials, cfg.sim
  curriculum(TrainConfig(run_dir=run_dir, preset=preset, device=device, sim=sim))  # type: ignore[arg-type]
  phase2 = run_dir / PHASE2_DIR / FINAL_NAME
  if not phase2.is_file():
    resume = bool(interval_checkpoints(run_dir / PHASE2_DIR))
    distill(
      DistillConfig(
        run_dir=run_dir,
        preset=preset,
        device=device,
        sim=sim,
        resume=resume,  # type: ignore[arg-type]
      )
    )
  default_seeds, default_trials = SMOKE_EVAL if preset == "smoke" else (5, 10)
  outs = {
    mode: evaluate(
      EvalConfig(
        checkpoint=phase2,
        out=run_dir / folder,
        seeds=seeds or default_seeds,
        trials=trials or default_trials,
        out_of_view=mode,  # type: ignore[arg-type]
        device=device,
        sim=sim,  # type: ignore[arg-type]
      )
    )
    for mode, folder in (("ground-truth", EVAL_DIR), ("none", STRICT_EVAL_DIR))
  }
  for path in build_report(outs["ground-truth"], strict_dir=outs["none"]):
    print(f"[dribble] wrote {path}")
  return outs["ground-truth"]
