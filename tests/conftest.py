"""Shared, session-scoped environments: building one costs about 10 s on the CPU."""

from __future__ import annotations

import os
import shutil

import mujoco
import numpy as np
import pytest

os.environ.setdefault("MJLAB_WARP_QUIET", "1")


def build_env(
  task_id: str,
  num_envs: int = 2,
  play: bool = True,
  sim: str = "warp",
  depth_stride: int = 1,
):
  from dribblelab.sim import env as sim_env
  from dribblelab.tasks.dribble.env_cfg import set_depth_stride

  cfg = sim_env.task_cfg(task_id, play=play)
  set_depth_stride(cfg, depth_stride)
  env = sim_env.build_env(cfg, num_envs, "cpu", sim)
  env.reset()
  return env


def run_with_stages_0_and_3(smoke_run, run):
  """A run directory ``run`` holding the smoke run's finished stages 0 and 3: what
  a robust fine-tune starts from (stage 3) and imitates (stage 0)."""
  for stage in ("stage0", "stage3"):
    (run / stage).mkdir(parents=True)
    shutil.copy(smoke_run / stage / "final.pt", run / stage / "final.pt")
  return run


def cast_every_ray(model, data, cam_id: int, rays) -> tuple[np.ndarray, np.ndarray]:
  """The reference the depth renderer's culling is held to: MuJoCo's ray casting
  of every pixel's ray from camera ``cam_id`` of ``data`` (its kinematics done),
  ``rays`` the renderer's (unit rays, planar factors, geom groups). Returns the
  planar depth [H*W] (float32, 0 = miss) and the geom each ray hit (-1: none)."""
  unit, planar, groups = rays
  rotation = data.cam_xmat[cam_id].reshape(3, 3)
  directions = np.ascontiguousarray(unit @ rotation.T).reshape(-1)
  dist = np.empty(unit.shape[0])
  geom = np.empty(unit.shape[0], dtype=np.int32)
  mujoco.mj_multiRay(
    model,
    data,
    data.cam_xpos[cam_id].copy(),
    directions,
    groups,
    1,
    -1,
    geom,
    dist,
    None,
    unit.shape[0],
    100.0,
  )
  return np.where(geom >= 0, dist * planar, 0.0).astype(np.float32), geom


@pytest.fixture(scope="session")
def depth_env():
  """The depth task: the head camera, every observation group, scenes that mix the
  three obstacle modes, and the head aimed from a supplied ball estimate."""
  env = build_env("Dribble-T1-Depth")
  yield env
  env.close()


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory):
  """A finished smoke curriculum (stages 0-3, two iterations each) on the CPU."""
  from dribblelab.train.phase1 import TrainConfig, curriculum

  run_dir = tmp_path_factory.mktemp("runs") / "smoke"
  curriculum(TrainConfig(run_dir=run_dir, preset="smoke", device="cpu"))
  return run_dir


@pytest.fixture(scope="session")
def distilled_run(smoke_run):
  """The smoke run with phase 2 (three iterations) distilled into RUN/phase2."""
  from dribblelab.configs import DistillConfig
  from dribblelab.train.distill import distill

  distill(DistillConfig(run_dir=smoke_run, preset="smoke", device="cpu"))
  return smoke_run
