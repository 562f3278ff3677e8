"""`dribble`: the command line. It parses (tyro) and dispatches; the work lives in
the train, eval and deploy modules."""

from __future__ import annotations

import os
import sys
import warnings
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Annotated, Any

import tyro

# rsl_rl imports torch.jit.script at import time; the deprecation is not ours to fix.
warnings.filterwarnings(
  "ignore", category=FutureWarning, message=".*torch.jit.script.*"
)

from dribblelab.eval.protocol import EvalConfig  # noqa: E402
from dribblelab.sim import SimBackend  # noqa: E402
from dribblelab.train.checkpoints import DribbleError  # noqa: E402
from dribblelab.train.phase1 import PresetName, TrainConfig  # noqa: E402


@dataclass
class CurriculumConfig:
  """Train stages 0-3 in order into one run directory, skipping finished stages."""

  run_dir: Path | None = None
  """Run directory; default: a fresh timestamped folder under runs/."""
  preset: PresetName = "auto"
  """smoke (CPU, minutes), cpu (real training on a CPU, with the walking stage
  first) or paper (GPU scale); auto picks paper on CUDA and smoke otherwise."""
  sim: SimBackend = "auto"
  """Physics backend: auto (Warp on CUDA, MuJoCo C on the CPU), warp or mujoco."""
  num_envs: int | None = None
  """Parallel environments (default: the preset's)."""
  learning_rate: float = 1.0e-3
  imitation_coef: float = TrainConfig.imitation_coef
  """lambda_imit of the DAgger term in stages 1-3."""
  from_scratch: bool = False
  """No walking stage: stage 0 from random weights (the paper's path)."""
  overwrite: bool = False
  """Retrain every stage, replacing what the run directory holds."""
  device: str = "auto"
  seed: int = 42

  def to_train(self) -> TrainConfig:
    return TrainConfig(**{f.name: getattr(self, f.name) for f in fields(self)})


@dataclass
class ReportConfig:
  """Write Tables 1-3 (md, tex, csv), summary.json and plots from an eval folder."""

  eval_dir: Annotated[Path, tyro.conf.Positional]
  """A folder written by `dribble eval` (trials.jsonl, protocol.json)."""
  strict: Path | None = None
  """A second folder: the same checkpoint evaluated with --out-of-view none, shown
  as labelled "ours, strict" rows beneath the main ones."""


@dataclass
class CurvesConfig:
  """Write learning curves (CSV + PNG per stage) from a run's training logs."""

  run_dir: Path
  """Run directory (walk/, stage0-3/, phase2/ with tensorboard event files)."""
  out: Path | None = None
  """Output folder; default: RUN/curves."""


@dataclass
class WalkCheckConfig:
  """Check a walking-stage checkpoint: fixed velocity commands in 8 directions per
  speed, fall rate and tracking error, and an MP4 of the fastest."""

  checkpoint: Annotated[Path, tyro.conf.Positional]
  """A checkpoint of the walking stage (RUN/walk/model_<it>.pt or final.pt)."""
  out: Path | None = None
  """Output folder; default: a walk_check/ folder beside the checkpoint."""
  speeds: tuple[float, ...] = (0.0, 0.3, 0.6)
  """Commanded speeds in m/s."""
  seconds: float = 10.0
  """Length of the check; errors count after the first 2 s."""
  video: bool = True
  """Also render walk.mp4 (one env at the fastest speed)."""
  device: str = "auto"
  """auto (CUDA if available), cpu, or a torch device such as cuda:1."""
  sim: SimBackend = "auto"
  """Physics backend: auto (Warp on CUDA, MuJoCo C on the CPU), warp or mujoco."""


@dataclass
class AblateConfig:
  """Evaluate the stage-1, -2 and -3 checkpoints of a run on every condition and
  write Table 4 (success rate per stage and condition)."""

  run_dir: Annotated[Path, tyro.conf.Positional]
  seeds: int = 5
  trials: int = 10
  num_envs: int = 50
  device: str = "auto"
  sim: SimBackend = "auto"
  """Physics backend: auto (Warp on CUDA, MuJoCo C on the CPU), warp or mujoco."""


@dataclass
class PipelineConfig:
  """Everything: stages 0-3, phase 2, evaluation of the deployable policy (the
  paper's protocol into RUN/eval, depth only into RUN/eval_strict), report."""

  run_dir: Path | None = None
  preset: PresetName = "auto"
  device: str = "auto"
  sim: SimBackend = "auto"
  """Physics backend: auto (Warp on CUDA, MuJoCo C on the CPU), warp or mujoco."""
  seeds: int | None = None
  """Evaluation seeds (default: 5 at paper scale, 1 at smoke scale)."""
  trials: int | None = None
  """Trials per seed (default: 10 at paper scale, 2 at smoke scale)."""


def _eval(cfg: EvalConfig) -> None:
  from dribblelab.eval.protocol import evaluate
  from dribblelab.eval.report import build_report

  out = evaluate(cfg)
  for path in build_report(out):
    print(f"[dribble] wrote {path}")


def _report(cfg: ReportConfig) -> None:
  from dribblelab.eval.report import build_report

  for path in build_report(cfg.eval_dir, strict_dir=cfg.strict):
    print(f"[dribble] wrote {path}")


def _curves(cfg: CurvesConfig) -> None:
  from dribblelab.eval.curves import write_curves

  for path in write_curves(cfg.run_dir, cfg.out or cfg.run_dir / "curves"):
    print(f"[dribble] wrote {path}")


def _walk_check(cfg: WalkCheckConfig) -> None:
  from dribblelab.eval.walk import check_walker
  from dribblelab.sim import resolve_backend
  from dribblelab.train.phase1 import resolve_device

  sim = resolve_backend(cfg.sim, resolve_device(cfg.device))
  out = cfg.out or cfg.checkpoint.parent / "walk_check"
  path = check_walker(
    cfg.checkpoint, cfg.speeds, cfg.seconds, out, cfg.device, sim, cfg.video
  )
  print(f"[dribble] wrote {path}")


def _ablate(cfg: AblateConfig) -> None:
  from dribblelab.eval.ablation import ablate

  for path in ablate(
    cfg.run_dir, cfg.seeds, cfg.trials, cfg.num_envs, cfg.device, cfg.sim
  ):
    print(f"[dribble] wrote {path}")


def _pipeline(cfg: PipelineConfig) -> None:
  from dribblelab.pipeline import run_pipeline

  run_pipeline(cfg.run_dir, cfg.preset, cfg.device, cfg.seeds, cfg.trials, cfg.sim)


def _train(cfg: TrainConfig) -> None:
  from dribblelab.train.phase1 import train_stage

  print(f"[dribble] stage {cfg.stage} finished: {train_stage(cfg)}")


def _curriculum(cfg: CurriculumConfig) -> None:
  from dribblelab.train.phase1 import curriculum

  for path in curriculum(cfg.to_train()):
    print(f"[dribble] {path}")


def _commands() -> dict[str, tuple[type, Any]]:
  from dribblelab.deploy.cli_configs import deploy_commands
  from dribblelab.train.distill import DistillConfig, distill

  return {
    "train": (TrainConfig, _train),
    "curriculum": (CurriculumConfig, _curriculum),
    "distill": (
      DistillConfig,
      lambda c: print(f"[dribble] phase 2 finished: {distill(c)}"),
    ),
    "eval": (EvalConfig, _eval),
    "ablate": (AblateConfig, _ablate),
    "report": (ReportConfig, _report),
    "curves": (CurvesConfig, _curves),
    "walk-check": (WalkCheckConfig, _walk_check),
    "pipeline": (PipelineConfig, _pipeline),
    **deploy_commands(),
  }


def main(argv: list[str] | None = None) -> int:
  os.environ.setdefault("MJLAB_WARP_QUIET", "1")
  commands = _commands()
  cfg = tyro.extras.subcommand_cli_from_dict(
    {name: config for name, (config, _) in commands.items()},
    args=argv,
    prog="dribble",
    description="Train, evaluate and deploy a vision-based dribbling policy for the Booster T1.",
  )
  handler = next(run for config, run in commands.values() if type(cfg) is config)
  try:
    handler(cfg)
  except DribbleError as exc:
    print(f"dribble: error: {exc}", file=sys.stderr)
    return 2
  return 0


if __name__ == "__main__":
  sys.exit(main())
