"""Build an mjlab env on the chosen simulation backend."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from mjlab.envs import ManagerBasedRlEnv, ManagerBasedRlEnvCfg
from mjlab.envs import manager_based_rl_env as _env_module

from dribblelab.sim import resolve_backend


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
  from dribblelab.sim.mujoco_c import MujocoCSimulation, cap_torch_threads

  cap_torch_threads()
  with _simulation_class(MujocoCSimulation):
    return ManagerBasedRlEnv(cfg, device=device, **kwargs)


def backend_of(env) -> str:
  """The backend an env (or a wrapper of one) runs on: ``warp`` or ``mujoco``."""
  sim = getattr(env, "unwrapped", env).sim
  return getattr(sim, "backend", "warp")
