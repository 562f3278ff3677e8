"""The command line itself: fast to start, every command's help, one flag style."""

from __future__ import annotations

import ast
import subprocess
import sys
import warnings
from dataclasses import is_dataclass
from pathlib import Path
from types import SimpleNamespace

import pytest

import dribblelab.configs
from dribblelab.cli import _explain_known_warnings, main

HEAVY = ("torch", "mjlab", "mujoco", "warp", "rsl_rl")


def test_the_cli_imports_neither_torch_nor_mjlab():
  code = (
    "import sys, dribblelab.cli, dribblelab.deploy.cli_configs; "
    f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))"
  )
  out = subprocess.run(
    [sys.executable, "-c", code], capture_output=True, text=True, check=True
  )
  assert out.stdout.strip() == "[]", out.stdout


# Each command and options its --help must name (choices included).
HELP: dict[str, tuple[str, ...]] = {
  "train": (
    "--stage {walk,0,1,2,3,robust}",
    "--run-dir",
    "--preset",
    "--resume",
    "--sim",
  ),
  "curriculum": ("--run-dir", "--preset {auto,smoke,cpu,paper}", "--overwrite"),
  "distill": (
    "--run-dir",
    "--preset {auto,smoke,cpu,paper}",
    "--num-mini-batches",
    "--resume",
    "--device",
  ),
  "eval": (
    "--condition [{no_obstacle,static,attacker}",
    "--first-seed",
    "--policy {auto,privileged,deployable,random,zero,shipped-privileged,shipped-deployable,shipped-stage3}",
    "--out-of-view {none,ground-truth}",
    # The privileged layout's terms, in order (spec.PRIVILEGED_LAYOUT), and none.
    "--oracle [{ball_pos,ball_vel,obstacle_pos,obstacle_vel,obstacle_present,none}",
  ),
  "ablate": ("--run-dir", "--seeds", "--trials", "--sim"),
  "report": ("--strict",),
  "compare": ("--out",),
  "curves": ("--run-dir", "--out", "--compare"),
  "walk-check": ("--speeds", "--video"),
  "ship": (
    "--name {shipped-privileged,shipped-deployable,shipped-stage3}",
    "--command",
    "--overwrite",
  ),
  "pipeline": ("--run-dir", "--preset", "--seeds"),
  "export": ("--run-dir", "--out"),
  "play": (
    "--policy {auto,privileged,deployable,random,zero,shipped-privileged,shipped-deployable,shipped-stage3}",
    "--condition {no_obstacle,static,attacker}",
    "--viewer {auto,native,viser}",
    "--host",
  ),
  "video": ("--policy", "--condition {no_obstacle,static,attacker}", "--seconds"),
  "bench": ("--env-counts", "--sims", "--out", "--distill-envs"),
  "probe": ("--policy", "--condition {no_obstacle,static,attacker}", "--steps"),
  "robot": (
    "--transport {sim,booster}",
    "--policy {shipped-privileged,shipped-deployable,shipped-stage3}",
    "--iface",
    "--dry-run",
    "--odom-drift",
  ),
}


@pytest.mark.parametrize("command", sorted(HELP))
def test_every_command_has_help(command, capsys, monkeypatch):
  monkeypatch.setenv("COLUMNS", "240")  # no option split across lines
  with pytest.raises(SystemExit) as exit_info:
    main([command, "--help"])
  assert exit_info.value.code == 0
  text = capsys.readouterr().out
  for option in HELP[command]:
    assert option in text, (command, option)


def test_the_top_level_help_lists_every_command(capsys):
  with pytest.raises(SystemExit) as exit_info:
    main(["--help"])
  assert exit_info.value.code == 0
  text = capsys.readouterr().out
  for command in HELP:
    assert command in text, command


def test_every_config_field_has_a_docstring():
  """tyro shows a field's docstring as its --help text: none may be missing."""
  source = Path(dribblelab.configs.__file__).read_text()
  configs = {
    name
    for name, value in vars(dribblelab.configs).items()
    if is_dataclass(value) and isinstance(value, type)  # classes, not role markers
  }
  missing = []
  for node in ast.parse(source).body:
    if not (isinstance(node, ast.ClassDef) and node.name in configs):
      continue
    body = node.body
    for i, statement in enumerate(body):
      if isinstance(statement, ast.AnnAssign):
        following = body[i + 1] if i + 1 < len(body) else None
        documented = isinstance(following, ast.Expr) and isinstance(
          following.value, ast.Constant
        )
        if not documented:
          missing.append(f"{node.name}.{statement.target.id}")
  assert not missing, missing
  assert len(configs) == 18


def test_the_run_directory_is_a_flag_everywhere():
  for config in vars(dribblelab.configs).values():
    if is_dataclass(config) and "run_dir" in config.__annotations__:
      assert "Positional" not in str(config.__annotations__["run_dir"]), config


def test_mjlab_train_refuses_the_stages_that_need_a_teacher():
  import mjlab.tasks  # noqa: F401  (registers the entry-point tasks)
  from mjlab.tasks.registry import load_runner_cls

  from dribblelab.errors import DribbleError
  from dribblelab.tasks.dribble.rl_cfg import TeacherRequiredRunner

  assert load_runner_cls("Dribble-T1-Stage0") is None
  for stage in (1, 2, 3):
    assert load_runner_cls(f"Dribble-T1-Stage{stage}") is TeacherRequiredRunner
  assert load_runner_cls("Dribble-T1-Robust") is TeacherRequiredRunner
  no_teacher = SimpleNamespace(alg=SimpleNamespace(teacher=None))
  with pytest.raises(DribbleError, match="dribble train --stage N"):
    TeacherRequiredRunner.learn(no_teacher, num_learning_iterations=1)


def test_the_multiccd_warning_is_explained_once(capsys, monkeypatch):
  monkeypatch.setattr(warnings, "showwarning", warnings.showwarning)  # put back
  message = (
    "MULTICCD is enabled, but the scene contains CCD pairs without multicontact "
    "support: [('CAPSULE', 'CYLINDER')]. At most 1 contact will be generated."
  )
  with warnings.catch_warnings():
    warnings.simplefilter("always")
    _explain_known_warnings()
    _explain_known_warnings()  # a second main() in the same process
    for _ in range(3):
      warnings.warn(message, UserWarning, stacklevel=1)
  err = capsys.readouterr().err
  assert err.count("[dribble] note:") == 1, err
  assert "[('CAPSULE', 'CYLINDER')]" in err and "MULTICCD is enabled" not in err
