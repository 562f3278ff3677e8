"""The curriculum ablation (the paper's Table 4): each stage's checkpoint on every
condition."""

from __future__ import annotations

from pathlib import Path

from dribblelab.checkpoints import final_checkpoint, load_checkpoint
from dribblelab.configs import AblateConfig, EvalConfig
from dribblelab.errors import DribbleError
from dribblelab.eval.protocol import evaluate
from dribblelab.eval.records import read_records
from dribblelab.report.metrics import summarize
from dribblelab.report.report import plot_ablation_heatmap, write_ablation_table
from dribblelab.spec import CONDITIONS as ALL_CONDITIONS

ABLATION_STAGES = (1, 2, 3)
"""Stage 0 is left out, as in the paper: it only teaches the shared prerequisite."""


def ablate(cfg: AblateConfig) -> list[Path]:
  """Evaluate the run's stages 1-3 on every condition and write Table 4."""
  run_dir, seeds, trials, num_envs = cfg.run_dir, cfg.seeds, cfg.trials, cfg.num_envs
  device, sim = cfg.device, cfg.sim
  checkpoints = {stage: final_checkpoint(run_dir, stage) for stage in ABLATION_STAGES}
  missing = [str(p) for p in checkpoints.values() if not p.is_file()]
  if missing:
    raise DribbleError(
      f"the ablation needs stages 1-3 of '{run_dir}', missing: {', '.join(missing)}; "
      "finish them with `dribble curriculum --run-dir RUN`."
    )
  # Refuse a bad stage-3 file before stage 1's results are written.
  for stage, checkpoint in checkpoints.items():
    load_checkpoint(checkpoint, f"stage-{stage} checkpoint")
  out = run_dir / "ablation"
  success: dict[int, dict[str, float | None]] = {}
  for stage, checkpoint in checkpoints.items():
    stage_out = evaluate(
      EvalConfig(
        checkpoint=checkpoint,
        out=out / f"stage{stage}",
        seeds=seeds,
        trials=trials,
        num_envs=num_envs,
        device=device,
        sim=sim,  # type: ignore[arg-type]
        policy="privileged",
        trajectories=0,
      )
    )
    records = read_records(stage_out / "trials.jsonl")
    success[stage] = {
      condition: summarize([r for r in records if r["condition"] == condition])["SR"]
      for condition in ALL_CONDITIONS
    }
  paths = write_ablation_table(success, out)
  paths.append(plot_ablation_heatmap(success, out / "ablation_heatmap.png"))
  return paths
