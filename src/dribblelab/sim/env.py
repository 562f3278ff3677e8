"""Build an mjlab env on the chosen simulation backend: :func:`build_env` is the
one way the project builds one (training, evaluation, the walk check, the viewer,
the benchmark and the robot's simulator all call it)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import mjlab.tasks  # noqa: F401  (registers the tasks of every installed package)
from mjlab.envs import ManagerBasedRlEnv, ManagerBasedRlEnvCfg
from mjlab.envs import manager_based_rl_env as _env_module
from mjlab.tasks.registry import load_env_cfg

from dribblelab.sim import resolve_backend
from dribblelab.sim.mujoco_c import MujocoCSimulation, cap_torch_threads


@contextmanager
def _simulation_class(cls: type) -> Iterator[None]:
  """mjlab 1.6.0 builds its ``Simulation`` inline in the env's constructor and has
  no backend registry yet (its open PR #1187 proposes one), so the class the
  constructor sees is swapped for the duration of that call only."""
  original = _env_module.Simulation
  _env_module.Simulation = cls  # type: ignore[misc]
  try:
    yield
  finally:
    _env_module.Simulation = original  # type: ignore[misc]


def make_env(
  cfg: ManagerBasedRlEnvCfg, device: str, sim: str = "auto", **kwargs
) -> ManagerBasedRlEnv:
  """An mjlab env of ``cfg`` whose physics runs on ``sim`` (auto, warp or mujoco)."""
  backend = resolve_backend(sim, device)
  if backend == "warp":
    return ManagerBasedRlEnv(cfg, device=device, **kwargs)

  cap_torch_threads()
  with _simulation_class(MujocoCSimulation):
    return ManagerBasedRlEnv(cfg, device=device, **kwargs)


def backend_of(env) -> str:
  """The backend an env (or a wrapper of one) runs on: ``warp`` or ``mujoco``."""
  sim = getattr(env, "unwrapped", env).sim
  return getattr(sim, "backend", "warp")


def task_cfg(task_id: str, play: bool = False) -> ManagerBasedRlEnvCfg:
  """The config of a registered task (its play variant with ``play``)."""
  return load_env_cfg(task_id, play=play)


def build_env(
  cfg: ManagerBasedRlEnvCfg,
  num_envs: int,
  device: str,
  sim: str = "auto",
  *,
  seed: int | None = None,
  manual_reset: bool = False,
  judged_outside: bool = False,
) -> ManagerBasedRlEnv:
  """An env of ``cfg`` with ``num_envs`` envs on ``sim``.

  ``seed`` sets the env's seed (None keeps the config's). ``manual_reset`` turns
  mjlab's auto-reset off, so the step that ends an episode can be measured before
  anything resets it (evaluation, the walk check). ``judged_outside`` drops the
  reward and metric terms: evaluation judges trials from the simulator's state
  (``eval.signals``), and on the CPU those terms took a third of an env step.
  """
  cfg.scene.num_envs = num_envs
  if seed is not None:
    cfg.seed = seed
  if manual_reset:
    cfg.auto_reset = False
  if judged_outside:
    cfg.rewards = {}
    cfg.metrics = {}
  return make_env(cfg, device, sim)
