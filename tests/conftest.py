"""Shared, session-scoped environments: building one costs about 10 s on the CPU."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MJLAB_WARP_QUIET", "1")


def build_env(task_id: str, num_envs: int = 2, play: bool = True):
  import mjlab.tasks  # noqa: F401  (registers the entry-point tasks)
  from mjlab.envs import ManagerBasedRlEnv
  from mjlab.tasks.registry import load_env_cfg

  cfg = load_env_cfg(task_id, play=play)
  cfg.scene.num_envs = num_envs
  env = ManagerBasedRlEnv(cfg, device="cpu")
  env.reset()
  return env


@pytest.fixture(scope="session")
def depth_env():
  """Stage 3 with the head camera: attacker scenes, every observation group."""
  env = build_env("Dribble-T1-Depth")
  yield env
  env.close()
