"""`dribble`: the command line. It parses (tyro) and dispatches; the work lives in
the train, eval and deploy modules."""

from __future__ import annotations

import contextlib
import io
import os
import sys
import warnings
from typing import Any

import tyro

from dribblelab.arguments import check_arguments

# Only configs are imported up here (no torch, no mjlab): `dribble --help` and the
# parsing of every command answer at once; each handler imports its work.
from dribblelab.configs import (
  AblateConfig,
  CompareConfig,
  CurriculumConfig,
  CurvesConfig,
  DistillConfig,
  EvalConfig,
  PipelineConfig,
  ProbeConfig,
  ReportConfig,
  RobotConfig,
  ShipConfig,
  TrainConfig,
  WalkCheckConfig,
)
from dribblelab.errors import DribbleError

__all__ = [
  "AblateConfig",
  "CompareConfig",
  "CurriculumConfig",
  "CurvesConfig",
  "PipelineConfig",
  "ProbeConfig",
  "ReportConfig",
  "WalkCheckConfig",
  "main",
]


def _eval(cfg: EvalConfig) -> None:
  from dribblelab.eval.protocol import evaluate
  from dribblelab.report.report import build_report

  out = evaluate(cfg)
  for path in build_report(out):
    print(f"[dribble] wrote {path}")


def _report(cfg: ReportConfig) -> None:
  from dribblelab.report.report import report

  for path in report(cfg):
    print(f"[dribble] wrote {path}")


def _curves(cfg: CurvesConfig) -> None:
  from dribblelab.report.curves import curves

  for path in curves(cfg):
    print(f"[dribble] wrote {path}")


def _compare(cfg: CompareConfig) -> None:
  from dribblelab.report.compare import compare

  print(compare(cfg), end="")
  if cfg.out is not None:
    print(f"[dribble] wrote {cfg.out}")


def _walk_check(cfg: WalkCheckConfig) -> None:
  from dribblelab.eval.walk import check_walker

  print(f"[dribble] wrote {check_walker(cfg)}")


def _probe(cfg: ProbeConfig) -> None:
  from dribblelab.eval.probe import probe_policy, write_probe

  result = probe_policy(cfg)
  for key, value in result.items():
    shown = f"{value:.4f}" if isinstance(value, float) else value
    print(f"[dribble] {key}: {shown}")
  if path := write_probe(result, cfg.out):
    print(f"[dribble] wrote {path}")


def _robot(cfg: RobotConfig) -> None:
  # Only the runtime's own modules: this process imports no torch and no mjlab.
  from dribblelab.robot.launch import run_robot

  for line in run_robot(cfg):
    print(f"[dribble] {line}")


def _ablate(cfg: AblateConfig) -> None:
  from dribblelab.ablation import ablate

  for path in ablate(cfg):
    print(f"[dribble] wrote {path}")


def _pipeline(cfg: PipelineConfig) -> None:
  from dribblelab.pipeline import run_pipeline

  run_pipeline(cfg)


def _train(cfg: TrainConfig) -> None:
  from dribblelab.train.phase1 import train_stage

  print(f"[dribble] stage {cfg.stage} finished: {train_stage(cfg)}")


def _curriculum(cfg: CurriculumConfig) -> None:
  from dribblelab.train.phase1 import curriculum

  for path in curriculum(cfg.to_train()):
    print(f"[dribble] {path}")


def _ship(cfg: ShipConfig) -> None:
  from dribblelab.deploy.export import ship_checkpoint

  entry = ship_checkpoint(cfg)
  print(f"[dribble] shipped {entry.name}: {entry.file}, sha256 {entry.sha256}")
  if entry.onnx:
    print(f"[dribble] and its ONNX export: {entry.onnx}, sha256 {entry.onnx_sha256}")


def _distill(cfg: DistillConfig) -> None:
  from dribblelab.train.distill import distill

  print(f"[dribble] phase 2 finished: {distill(cfg)}")


def _commands() -> dict[str, tuple[type, Any]]:
  from dribblelab.deploy.cli_configs import deploy_commands

  return {
    "train": (TrainConfig, _train),
    "curriculum": (CurriculumConfig, _curriculum),
    "distill": (DistillConfig, _distill),
    "eval": (EvalConfig, _eval),
    "ablate": (AblateConfig, _ablate),
    "report": (ReportConfig, _report),
    "compare": (CompareConfig, _compare),
    "curves": (CurvesConfig, _curves),
    "walk-check": (WalkCheckConfig, _walk_check),
    "probe": (ProbeConfig, _probe),
    "robot": (RobotConfig, _robot),
    "ship": (ShipConfig, _ship),
    "pipeline": (PipelineConfig, _pipeline),
    **deploy_commands(),
  }


BOX_CHARACTERS = "│╭╮╰╯─"


def one_line(tyro_message: str) -> str:
  """tyro's boxed parse error as one line: its first paragraph (what is wrong)
  and its last line (where the help is), the box drawing dropped."""
  paragraphs: list[list[str]] = [[]]
  for raw in tyro_message.splitlines():
    line = raw.strip(BOX_CHARACTERS + " ")
    if line:
      paragraphs[-1].append(line)
    elif "─" in raw:  # a rule inside the box (or its bottom edge)
      paragraphs.append([])
  parts = [p for p in paragraphs if p]
  if not parts:
    return "could not parse the command line; run dribble --help."
  what = " ".join(parts[0][1:] if len(parts[0]) > 1 else parts[0])
  where = parts[-1][-1] if len(parts) > 1 else ""
  return f"{what} {where}".strip()


def _parse(commands: dict[str, tuple[type, Any]], argv: list[str] | None):
  """tyro's parse of ``argv``; a parse error becomes one ``dribble: error:`` line
  on stderr and SystemExit(2) (help and its exit 0 pass through unchanged)."""
  captured = io.StringIO()
  try:
    with contextlib.redirect_stderr(captured):
      return tyro.extras.subcommand_cli_from_dict(
        {name: config for name, (config, _) in commands.items()},
        args=argv,
        prog="dribble",
        description="Train, evaluate and deploy a vision-based dribbling policy "
        "for the Booster T1.",
      )
  except SystemExit as exc:
    if exc.code in (0, None):
      sys.stderr.write(captured.getvalue())
      raise
    print(f"dribble: error: {one_line(captured.getvalue())}", file=sys.stderr)
    raise SystemExit(2) from None


MULTICCD_PREFIX = "MULTICCD is enabled"


def _explain_known_warnings() -> None:
  """Say once what MuJoCo Warp's MULTICCD warning means, instead of repeating it
  at every env build (a checkpoint load resets Python's once-only registry)."""
  show = warnings.showwarning
  if getattr(show, "explains_multiccd", False):  # main() called again
    return
  explained = False

  def showwarning(message, category, filename, lineno, file=None, line=None):
    nonlocal explained
    text = str(message)
    if not text.startswith(MULTICCD_PREFIX):
      show(message, category, filename, lineno, file, line)
      return
    if not explained:
      pairs = text[text.find("[") : text.rfind("]") + 1]
      print(
        f"[dribble] note: MuJoCo Warp gives these geom pairs at most one contact "
        f"each: {pairs}. Expected: the T1's limbs are cylinders and boxes and the "
        "obstacle is a capsule (see dribblelab/scene/obstacle.py). Said once, not "
        "at every env build.",
        file=sys.stderr,
      )
      explained = True

  showwarning.explains_multiccd = True  # type: ignore[attr-defined]
  warnings.showwarning = showwarning


def main(argv: list[str] | None = None) -> int:
  os.environ.setdefault("MJLAB_WARP_QUIET", "1")
  # rsl_rl calls torch.jit.script at import time; the deprecation is not ours.
  warnings.filterwarnings(
    "ignore", category=FutureWarning, message=".*torch.jit.script.*"
  )
  _explain_known_warnings()
  commands = _commands()
  cfg = _parse(commands, argv)  # a parse error exits with status 2, as argparse's
  handler = next(run for config, run in commands.values() if type(cfg) is config)
  try:
    check_arguments(cfg)  # every path and number, before any work
    handler(cfg)
  except DribbleError as exc:
    print(f"dribble: error: {exc}", file=sys.stderr)
    return 2
  return 0


if __name__ == "__main__":
  sys.exit(main())
