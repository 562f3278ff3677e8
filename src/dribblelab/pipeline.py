"""The whole pipeline in one command: stages 0-3, phase 2, evaluation, report."""

from __future__ import annotations

from pathlib import Path

from dribblelab.eval.protocol import EvalConfig, evaluate
from dribblelab.eval.report import build_report
from dribblelab.train.checkpoints import FINAL_NAME, interval_checkpoints
from dribblelab.train.distill import PHASE2_DIR, DistillConfig, distill
from dribblelab.train.phase1 import (
  TrainConfig,
  curriculum,
  default_run_dir,
  resolve_device,
  resolve_preset,
)

SMOKE_EVAL = (1, 2)
"""(seeds, trials) at the smoke preset: one trial per env is enough to run every
piece; the paper's 5 x 10 is the default at paper scale."""


def run_pipeline(
  run_dir: Path | None,
  preset: str,
  device: str,
  seeds: int | None,
  trials: int | None,
  sim: str = "auto",
) -> Path:
  """Returns the evaluation folder of the deployable policy."""
  run_dir = run_dir or default_run_dir()
  device = resolve_device(device)
  preset = resolve_preset(preset, device)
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
  out = evaluate(
    EvalConfig(
      checkpoint=phase2,
      out=run_dir / "eval",
      seeds=seeds or default_seeds,
      trials=trials or default_trials,
      device=device,
      sim=sim,  # type: ignore[arg-type]
    )
  )
  for path in build_report(out):
    print(f"[dribble] wrote {path}")
  return out
