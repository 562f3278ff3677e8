"""Every command, every bad input (issue 29): a matrix generated from the commands'
own configs, files written whole or not at all, one evaluation per folder.

The matrix walks every `dribble` subcommand and, for each argument, feeds the bad
values its role and type call for (a path under a regular file, a folder that
cannot be written, a missing or empty file, a folder where a file is expected, zero
and negative counts, NaN and inf, an unknown choice). Each must end with exit
status 2 and one line naming the argument, before any work: no command handler
runs, no env is built, no checkpoint is read, and no file changes.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
import typing
from dataclasses import fields
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

import pytest

from dribblelab import cli
from dribblelab.arguments import flag_of, roles_of
from dribblelab.errors import DribbleError
from dribblelab.files import LOCK_NAME, OutputLock, atomic_write_bytes

COMMANDS = cli._commands()

# The smallest valid request of each command that has required arguments; "{ok}"
# is a non-empty file, "{dir}" an existing folder. Everything else is at its default.
BASE: dict[str, dict[str, str]] = {
  "eval": {"policy": "zero"},
  "ablate": {"run_dir": "{dir}"},
  "report": {"eval_dir": "{dir}"},
  "compare": {"first": "{dir}", "second": "{dir}"},
  "curves": {"run_dir": "{dir}"},
  "walk-check": {"checkpoint": "{ok}"},
  "ship": {"checkpoint": "{ok}", "name": "shipped-stage3", "command": "x"},
  "export": {"run_dir": "{dir}"},
}


class Tree:
  """The files the bad values point at, and a checksum of all of them."""

  def __init__(self, root: Path) -> None:
    self.root = root
    self.ok = root / "ok.pt"
    self.ok.write_bytes(b"not really a checkpoint, never read")
    self.folder = root / "folder"
    self.folder.mkdir()
    (self.folder / "inside.txt").write_text("keep me\n")
    self.regular = root / "a_file"
    self.regular.write_text("a regular file\n")
    self.empty = root / "empty.pt"
    self.empty.touch()
    self.locked = root / "locked"
    self.locked.mkdir()
    self.locked_ok = _make_unwritable(self.locked)

  def bad_paths(self, kind: str) -> dict[str, Path]:
    under_file = self.regular / "sub"
    missing = self.root / "missing" / "x.pt"
    cases = {
      "input_file": {
        "missing": missing,
        "empty": self.empty,
        "folder": self.folder,
        "under_file": under_file,
      },
      "input_dir": {
        "missing": missing,
        "a_file": self.regular,
        "under_file": under_file,
      },
      "input_path": {"missing": missing, "empty": self.empty, "under_file": under_file},
      "output_dir": {
        "under_file": under_file,
        "a_file": self.regular,
        "unwritable": self.locked / "out",
      },
      "output_file": {
        "under_file": under_file / "x.json",
        "folder": self.folder,
        "unwritable": self.locked / "x.json",
      },
      "input_output_dir": {
        "missing": missing,
        "a_file": self.regular,
        "unwritable": self.locked,
      },
    }
    return cases.get(kind, {})

  def checksums(self) -> dict[str, str]:
    return {
      str(p.relative_to(self.root)): hashlib.sha256(p.read_bytes()).hexdigest()
      for p in sorted(self.root.rglob("*"))
      if p.is_file()
    }


def _make_unwritable(folder: Path) -> bool:
  """Make ``folder`` refuse new files, even to root (an immutable attribute), or
  to this user (mode 555). False where neither is possible here."""
  if os.geteuid() == 0:
    if shutil.which("chattr") is None:
      return False
    done = subprocess.run(["chattr", "+i", str(folder)], capture_output=True)
    return done.returncode == 0
  folder.chmod(0o555)
  return True


def _restore_writable(folder: Path) -> None:
  if os.geteuid() == 0:
    subprocess.run(["chattr", "-i", str(folder)], capture_output=True)
  else:
    folder.chmod(0o755)


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
  made = Tree(tmp_path_factory.mktemp("bad_inputs"))
  yield made
  _restore_writable(made.locked)


def _literal_of(hint: Any) -> tuple | None:
  """The choices of a Literal field (inside Annotated, Optional or a tuple)."""
  if get_origin(hint) is typing.Annotated:
    hint = get_args(hint)[0]
  if get_origin(hint) is Literal:
    return get_args(hint)
  for arg in get_args(hint):
    if arg is not type(None) and (found := _literal_of(arg)) is not None:
      return found
  return None


def _is_float(hint: Any) -> bool:
  if get_origin(hint) is typing.Annotated:
    hint = get_args(hint)[0]
  return hint is float or float in get_args(hint)


def _bad_numbers(kind: str) -> dict[str, str]:
  return {
    "count": {"zero": "0", "negative": "-1"},
    "non_negative": {"negative": "-1"},
    "positive": {"zero": "0", "negative": "-1"},
    "fraction": {"negative": "-0.5", "above_one": "1.5"},
    "port": {"negative": "-1", "too_big": "70000"},
  }.get(kind, {})


_PATH_NAMES = {
  "input_file": ("missing", "empty", "folder", "under_file"),
  "input_dir": ("missing", "a_file", "under_file"),
  "input_path": ("missing", "empty", "under_file"),
  "output_dir": ("under_file", "a_file", "unwritable"),
  "output_file": ("under_file", "folder", "unwritable"),
  "input_output_dir": ("missing", "a_file", "unwritable"),
}
"""The bad paths each path role gets (keys of :meth:`Tree.bad_paths`)."""


def _cases() -> list[tuple[str, str, str, str]]:
  """(command, field, case, value): a path case's value is its role ("input_file:
  empty" reads ``tree.bad_paths("input_file")["empty"]``), any other's the text
  given on the command line."""
  cases = []
  for command, (config, _) in COMMANDS.items():
    hints = typing.get_type_hints(config, include_extras=True)
    for field in fields(config):
      hint = hints[field.name]
      for role in roles_of(hint):
        for name in _PATH_NAMES.get(role.kind, ()):
          cases.append((command, field.name, f"{role.kind}:{name}", role.kind))
        for name, value in _bad_numbers(role.kind).items():
          cases.append((command, field.name, name, value))
      if _is_float(hint):
        cases += [
          (command, field.name, "nan", "nan"),
          (command, field.name, "inf", "inf"),
        ]
      if _literal_of(hint) is not None:
        cases.append((command, field.name, "unknown_choice", "bogus-choice"))
  return cases


CASES = _cases()


def _argv(command: str, overrides: dict[str, str], tree: Tree) -> list[str]:
  config = COMMANDS[command][0]
  hints = typing.get_type_hints(config, include_extras=True)
  values = {**BASE.get(command, {}), **overrides}
  argv = [command]
  for field in fields(config):
    if field.name not in values:
      continue
    value = values[field.name].format(ok=tree.ok, dir=tree.folder)
    flag = flag_of(field.name, hints[field.name])
    argv += [value] if not flag.startswith("--") else [flag, value]
  return argv


def _status(argv: list[str]) -> int:
  """``dribble argv``'s exit status (a parse error exits through SystemExit)."""
  try:
    return cli.main(argv)
  except SystemExit as exc:
    return exc.code if isinstance(exc.code, int) else 1


class HeavyWork(AssertionError):
  """Raised if a case gets past the argument checks into real work."""


@pytest.fixture
def no_heavy_work(monkeypatch):
  """Fail any case that runs a handler, builds an env or reads a checkpoint."""
  import torch

  import dribblelab.sim.env as sim_env

  def refuse(*args, **kwargs):
    raise HeavyWork("heavy work started before the bad argument was refused")

  monkeypatch.setattr(sim_env, "make_env", refuse)
  monkeypatch.setattr(torch, "load", refuse)
  guarded = {name: (config, refuse) for name, (config, _) in COMMANDS.items()}
  monkeypatch.setattr(cli, "_commands", lambda: guarded)


def test_the_matrix_covers_every_command_and_kind_of_bad_value():
  commands = {c[0] for c in CASES}
  assert commands == set(COMMANDS), set(COMMANDS) - commands
  names = {c[2].split(":")[-1] for c in CASES}
  for wanted in ("under_file", "unwritable", "missing", "empty", "folder", "zero"):
    assert wanted in names
  for wanted in ("negative", "nan", "inf", "unknown_choice"):
    assert wanted in names
  assert len(CASES) > 200


@pytest.mark.parametrize(
  ("command", "field", "case", "value"),
  CASES,
  ids=[f"{c}-{f}-{k}" for c, f, k, _ in CASES],
)
def test_a_bad_argument_is_refused_in_one_line_before_any_work(
  tree, no_heavy_work, capsys, command, field, case, value
):
  if case.endswith("unwritable") and not tree.locked_ok:
    pytest.skip("this machine cannot make a folder unwritable")
  if ":" in case:
    bad = str(tree.bad_paths(value)[case.split(":")[1]])
  else:
    bad = value
  before = tree.checksums()
  argv = _argv(command, {field: bad}, tree)
  status = _status(argv)
  err = capsys.readouterr().err
  lines = [line for line in err.splitlines() if line.strip()]
  assert status == 2, (argv, err)
  assert len(lines) == 1 and lines[0].startswith("dribble: error: "), (argv, err)
  config = COMMANDS[command][0]
  hint = typing.get_type_hints(config, include_extras=True)[field]
  flag = flag_of(field, hint)
  assert flag in lines[0] or flag.upper() in lines[0].upper(), (flag, lines[0])
  assert "Traceback" not in err
  assert tree.checksums() == before


def test_valid_base_requests_pass_the_checks(tree):
  """The base requests the matrix varies are themselves accepted by the checks (so
  each case fails for its own bad value)."""
  from dribblelab.arguments import check_arguments

  for command in COMMANDS:
    argv = _argv(command, {}, tree)
    cfg = cli._parse(COMMANDS, argv)
    check_arguments(cfg)


# --- files written whole or not at all ------------------------------------------

WRITER = """
import sys
from pathlib import Path
from dribblelab.files import atomic_output
path = Path(sys.argv[1])
with atomic_output(path) as tmp:
  with tmp.open("wb") as f:
    f.write(b"new" * 1000)
    f.flush()
    Path(sys.argv[2]).touch()  # mid-file: tell the test to kill now
    while True:
      f.write(b"x" * 65536)
"""


def test_a_writer_killed_mid_file_leaves_the_old_file_whole(tmp_path):
  target = tmp_path / "trials.jsonl"
  target.write_bytes(b'{"old": 1}\n')
  started = tmp_path / "started"
  writer = subprocess.Popen([sys.executable, "-c", WRITER, str(target), str(started)])
  deadline = time.monotonic() + 60
  while not started.exists():
    assert time.monotonic() < deadline and writer.poll() is None
    time.sleep(0.02)
  time.sleep(0.1)
  writer.send_signal(signal.SIGKILL)
  writer.wait()
  assert target.read_bytes() == b'{"old": 1}\n'
  # The half-written temporary is hidden and named apart: nothing reads it.
  leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".trials.")]
  assert len(leftovers) == 1 and leftovers[0].endswith(".tmp.jsonl")


def test_an_atomic_write_that_fails_leaves_the_target_and_no_temporary(tmp_path):
  target = tmp_path / "table.md"
  target.write_text("old\n")
  from dribblelab.files import atomic_output

  with pytest.raises(RuntimeError), atomic_output(target) as tmp:
    tmp.write_text("half")
    raise RuntimeError("the writer failed")
  assert target.read_text() == "old\n"
  assert [p.name for p in tmp_path.iterdir()] == ["table.md"]
  atomic_write_bytes(target, b"new\n")
  assert target.read_bytes() == b"new\n"


# --- one evaluation per folder ---------------------------------------------------

HOLDER = """
import sys, time
from pathlib import Path
from dribblelab.files import OutputLock
with OutputLock(Path(sys.argv[1]), "--out"):
  Path(sys.argv[2]).touch()
  time.sleep(120)
"""


def test_a_second_evaluation_into_the_same_folder_refuses(tmp_path, capsys):
  out = tmp_path / "eval"
  out.mkdir()
  (out / "trials.jsonl").write_text('{"condition": "static"}\n')
  ready = tmp_path / "ready"
  first = subprocess.Popen([sys.executable, "-c", HOLDER, str(out), str(ready)])
  try:
    deadline = time.monotonic() + 60
    while not ready.exists():
      assert time.monotonic() < deadline and first.poll() is None
      time.sleep(0.02)
    before = (out / "trials.jsonl").read_bytes()
    status = _status(
      ["eval", "--policy", "zero", "--out", str(out), "--seeds", "1", "--trials", "1"]
    )
    err = capsys.readouterr().err
    assert status == 2
    assert f"pid {first.pid}" in err and "another dribble process" in err
    assert (out / "trials.jsonl").read_bytes() == before
  finally:
    first.kill()
    first.wait()


def test_a_lock_left_by_a_dead_process_is_taken_over(tmp_path):
  out = tmp_path / "eval"
  out.mkdir()
  dead = subprocess.Popen([sys.executable, "-c", HOLDER, str(out), str(tmp_path / "r")])
  deadline = time.monotonic() + 60
  while not (tmp_path / "r").exists():
    assert time.monotonic() < deadline
    time.sleep(0.02)
  dead.kill()  # killed while holding it: the kernel releases the lock
  dead.wait()
  with OutputLock(out, "--out"):
    assert (out / LOCK_NAME).read_text().strip() == str(os.getpid())
  with OutputLock(out, "--out"):  # and released again on exit
    pass


def test_atomic_files_get_the_usual_mode(tmp_path):
  fresh = tmp_path / "fresh.json"
  atomic_write_bytes(fresh, b"{}")
  mask = os.umask(0)
  os.umask(mask)
  assert fresh.stat().st_mode & 0o777 == 0o666 & ~mask
  kept = tmp_path / "kept.json"
  kept.write_text("old")
  kept.chmod(0o640)
  atomic_write_bytes(kept, b"new")
  assert kept.stat().st_mode & 0o777 == 0o640


def test_a_default_output_folder_that_cannot_be_written_is_refused_too(
  tmp_path, no_heavy_work, capsys
):
  """`dribble eval CHECKPOINT` writes beside the checkpoint by default: where that
  folder is read-only, it refuses before reading the checkpoint."""
  run = tmp_path / "run"
  run.mkdir()
  (run / "model.pt").write_bytes(b"x")
  if not _make_unwritable(run):
    pytest.skip("this machine cannot make a folder unwritable")
  try:
    import dribblelab.eval.protocol as protocol

    cfg = cli.EvalConfig(checkpoint=run / "model.pt", sim="mujoco", device="cpu")
    with pytest.raises(DribbleError, match=r"--out \(default\).*cannot be written"):
      protocol.evaluate(cfg)
  finally:
    _restore_writable(run)
