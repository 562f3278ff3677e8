"""The package's import graph: no cycles, and the lower layers never reach up.

Read from the source with ``ast`` (nothing is imported), so module-level and
function-level imports count alike.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = "dribblelab"
SRC = Path(__file__).resolve().parents[1] / "src"


def _modules() -> dict[str, tuple[Path, bool]]:
  """Every module of the package: dotted name -> (file, is a package)."""
  found = {}
  for path in sorted((SRC / PACKAGE).rglob("*.py")):
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    is_package = parts[-1] == "__init__"
    if is_package:
      parts = parts[:-1]
    found[".".join(parts)] = (path, is_package)
  return found


def _owner(name: str, modules: dict[str, tuple[Path, bool]]) -> str | None:
  """The module that ``name`` (a module or a name inside one) lives in."""
  while name and name not in modules:
    name = name.rpartition(".")[0]
  return name or None


def _imports(
  module: str, path: Path, is_package: bool, modules: dict[str, tuple[Path, bool]]
) -> set[str]:
  """The package's modules that ``module`` imports, anywhere in its file."""
  package = module if is_package else module.rpartition(".")[0]
  targets: set[str | None] = set()
  for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
    if isinstance(node, ast.Import):
      for alias in node.names:
        if alias.name.split(".")[0] == PACKAGE:
          targets.add(_owner(alias.name, modules))
    elif isinstance(node, ast.ImportFrom):
      if node.level:
        base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
        source = ".".join(base + ([node.module] if node.module else []))
      else:
        source = node.module or ""
      if source.split(".")[0] != PACKAGE:
        continue
      for alias in node.names:
        submodule = f"{source}.{alias.name}"
        targets.add(submodule if submodule in modules else _owner(source, modules))
  targets.discard(None)
  targets.discard(module)
  return {t for t in targets if t is not None}


def import_graph() -> dict[str, set[str]]:
  modules = _modules()
  return {m: _imports(m, path, pkg, modules) for m, (path, pkg) in modules.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
  """One import cycle (as a path that returns to its start), or None."""
  state: dict[str, int] = {}  # 1: on the current path, 2: done
  stack: list[str] = []

  def visit(node: str) -> list[str] | None:
    state[node] = 1
    stack.append(node)
    for dep in sorted(graph.get(node, ())):
      if state.get(dep) == 1:
        return stack[stack.index(dep) :] + [dep]
      if dep not in state:
        cycle = visit(dep)
        if cycle:
          return cycle
    stack.pop()
    state[node] = 2
    return None

  for node in sorted(graph):
    if node not in state:
      cycle = visit(node)
      if cycle:
        return cycle
  return None


def _within(module: str, room: str) -> bool:
  name = f"{PACKAGE}.{room}"
  return module == name or module.startswith(name + ".")


def _reaching(graph: dict[str, set[str]], room: str, banned: tuple[str, ...]):
  return sorted(
    f"{m} -> {dep}"
    for m, deps in graph.items()
    if _within(m, room)
    for dep in deps
    if any(_within(dep, b) for b in banned)
  )


def test_the_graph_sees_the_package() -> None:
  graph = import_graph()
  assert f"{PACKAGE}.spec" in graph
  assert f"{PACKAGE}.spec" in graph[f"{PACKAGE}.eval.metrics"]
  # Function-level imports count too.
  assert f"{PACKAGE}.policy.visual" in graph[f"{PACKAGE}.policy.build"]


def test_find_cycle_reports_the_cycle() -> None:
  assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
  assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle() -> None:
  cycle = find_cycle(import_graph())
  assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_tasks_import_neither_train_nor_eval() -> None:
  assert _reaching(import_graph(), "tasks", ("train", "eval")) == []


def test_policy_imports_neither_train_eval_nor_tasks() -> None:
  assert _reaching(import_graph(), "policy", ("train", "eval", "tasks")) == []


def test_spec_imports_nothing_of_the_package() -> None:
  assert import_graph()[f"{PACKAGE}.spec"] == set()


def test_train_and_eval_are_siblings() -> None:
  """Neither imports the other; what both need (checkpoint reading, log tags, the
  control step) lives below them."""
  graph = import_graph()
  assert _reaching(graph, "train", ("eval", "report")) == []
  shim = f"{PACKAGE}.eval.metrics"  # the old home of summarize, kept importable
  eval_up = [
    edge
    for edge in _reaching(graph, "eval", ("train", "report"))
    if not edge.startswith(shim + " ")
  ]
  assert eval_up == []


def test_reporting_reads_only_the_records_of_eval() -> None:
  graph = import_graph()
  assert _reaching(graph, "report", ("train",)) == []
  reached = {
    dep
    for m, deps in graph.items()
    if _within(m, "report")
    for dep in deps
    if _within(dep, "eval")
  }
  assert reached <= {f"{PACKAGE}.eval.records"}, reached


def test_policy_and_configs_stay_low() -> None:
  graph = import_graph()
  assert _reaching(graph, "policy", ("configs",)) == []
  assert f"{PACKAGE}.shipped" not in graph[f"{PACKAGE}.configs"]


def test_every_env_is_built_by_one_builder() -> None:
  """Only sim/env.py constructs an env: the rest call its build_env."""
  callers = sorted(
    path.relative_to(SRC).as_posix()
    for path in (SRC / PACKAGE).rglob("*.py")
    if path.name != "env.py"
    and ("make_env(" in path.read_text() or "ManagerBasedRlEnv(" in path.read_text())
  )
  assert callers == [], callers


# Where an import inside a function is the point, and why; everywhere else imports
# sit at the top of the module, where a reader looks for them.
DEFERRED_IMPORTS_ALLOWED: dict[str, str] = {
  # The command dispatch: `dribble --help` and a bad argument's error must answer
  # without loading torch or mjlab (tests/test_cli.py times none, asserts that).
  f"{PACKAGE}.cli": "dispatch",
  f"{PACKAGE}.deploy.cli_configs": "dispatch",
}
OPTIONAL_AT_CALL = {
  "viser",  # the browser viewer, only when one is asked for
  "pyrealsense2",  # the robot extra: the camera, only on the robot
  "booster_robotics_sdk_python",  # the robot extra: the T1's SDK
  # pyplot picks its backend when first imported: a notebook importing the
  # package keeps its own until a plot is written.
  "matplotlib",
  "matplotlib.pyplot",
}


def _deferred_imports(path: Path) -> list[tuple[int, str]]:
  """(line, module) of every import inside a function of ``path``."""
  found = []
  for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
      for sub in ast.walk(node):
        if isinstance(sub, ast.Import):
          found += [(sub.lineno, alias.name) for alias in sub.names]
        elif isinstance(sub, ast.ImportFrom):
          found.append((sub.lineno, "." * sub.level + (sub.module or "")))
  return found


def test_imports_inside_functions_only_where_they_are_the_point() -> None:
  modules = _modules()
  misplaced = [
    f"{module}:{line} imports {name}"
    for module, (path, _) in modules.items()
    if module not in DEFERRED_IMPORTS_ALLOWED
    for line, name in _deferred_imports(path)
    if name not in OPTIONAL_AT_CALL
  ]
  assert misplaced == [], misplaced


def test_the_deferred_import_check_sees_one(tmp_path: Path) -> None:
  sample = tmp_path / "sample.py"
  sample.write_text("import os\n\ndef f():\n  from json import dumps\n  return dumps\n")
  assert _deferred_imports(sample) == [(4, "json")]


def test_importing_the_scene_first_still_registers_the_tasks() -> None:
  """Importing mjlab loads this package's tasks (its ``mjlab.tasks`` entry point),
  and they read the scene's names: a script whose first import is
  ``dribblelab.scene`` must not find that package half-built, which mjlab would
  only warn about, leaving no dribbling task registered."""
  import subprocess
  import sys

  probe = (
    "import dribblelab.scene\n"
    "from mjlab.tasks.registry import list_tasks\n"
    "print(sum(t.startswith('Dribble-T1-') for t in list_tasks()))\n"
  )
  done = subprocess.run(
    [sys.executable, "-c", probe], capture_output=True, text=True, timeout=300
  )
  assert done.returncode == 0, done.stderr[-2000:]
  assert "Failed to load task package" not in done.stderr, done.stderr[-2000:]
  assert int(done.stdout.strip().splitlines()[-1]) > 0
