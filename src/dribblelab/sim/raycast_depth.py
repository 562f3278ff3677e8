"""Planar depth images on the CPU by MuJoCo's own ray casting (``mj_multiRay``).

This is the quantity mjlab's Warp camera sensor gives (``data.depth``,
``[B, H, W, 1]``, planar: distance along the camera's optical axis, 0.0 where a
ray hits nothing), computed per env from that env's kinematics, with one ray
through each pixel centre and the camera's vertical field of view. Only the geom
groups the camera sensor renders are hit. The envs are split among threads, each
with its own ``MjData``; MuJoCo's ray casting releases the GIL.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import mujoco
import numpy as np
import torch

RAY_CUTOFF_M = 100.0
"""Geoms farther than this are ignored (far beyond any depth the task clips to)."""


@dataclass
class DepthCamera:
  """One camera to render: its MuJoCo id, image size and geom groups."""

  cam_id: int
  height: int
  width: int
  geom_groups: tuple[int, ...]


def pixel_rays(
  height: int, width: int, fovy_deg: float
) -> tuple[np.ndarray, np.ndarray]:
  """Unit ray directions through pixel centres in the camera frame ``[H*W, 3]``
  (MuJoCo cameras look along -z, image y up), and for each ray the factor that
  turns a distance along it into planar depth."""
  focal = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
  u = (np.arange(width) + 0.5 - 0.5 * width) / focal
  v = -(np.arange(height) + 0.5 - 0.5 * height) / focal
  uu, vv = np.meshgrid(u, v)  # [H, W], row 0 at the top of the image
  rays = np.stack([uu, vv, -np.ones_like(uu)], axis=-1).reshape(-1, 3)
  norm = np.linalg.norm(rays, axis=-1)
  return rays / norm[:, None], 1.0 / norm


class RaycastDepthRenderer:
  """Renders every depth camera of every env from the envs' ``qpos`` and mocap poses."""

  def __init__(
    self, model: mujoco.MjModel, cameras: list[DepthCamera], num_envs: int, threads: int
  ) -> None:
    self._model = model
    self._cameras = cameras
    self.num_envs = num_envs
    self._threads = max(1, min(threads, num_envs))
    self._pool = ThreadPoolExecutor(self._threads, thread_name_prefix="depth")
    self._datas = [mujoco.MjData(model) for _ in range(self._threads)]
    self._rays = []
    for cam in cameras:
      unit, planar = pixel_rays(
        cam.height, cam.width, float(model.cam_fovy[cam.cam_id])
      )
      groups = np.zeros(mujoco.mjNGROUP, dtype=np.uint8)
      groups[list(cam.geom_groups)] = 1
      self._rays.append((unit, planar, groups))
    self.depth = {
      cam.cam_id: torch.zeros(num_envs, cam.height, cam.width, 1) for cam in cameras
    }
    """Per camera id, the latest frames ``[B, H, W, 1]`` (float32, 0 = miss)."""

  def render(
    self, qpos: np.ndarray, mocap_pos: np.ndarray, mocap_quat: np.ndarray
  ) -> None:
    """Render every env; arrays are ``[B, ...]`` in MjData's layout."""
    chunks = np.array_split(np.arange(self.num_envs), self._threads)
    futures = [
      self._pool.submit(self._render_envs, data, ids, qpos, mocap_pos, mocap_quat)
      for data, ids in zip(self._datas, chunks, strict=True)
      if ids.size
    ]
    for future in futures:
      future.result()

  def _render_envs(
    self,
    data: mujoco.MjData,
    env_ids: np.ndarray,
    qpos: np.ndarray,
    mocap_pos: np.ndarray,
    mocap_quat: np.ndarray,
  ) -> None:
    model = self._model
    for env in env_ids:
      data.qpos[:] = qpos[env]
      if model.nmocap:
        data.mocap_pos[:] = mocap_pos[env]
        data.mocap_quat[:] = mocap_quat[env]
      mujoco.mj_kinematics(model, data)
      mujoco.mj_camlight(model, data)
      for cam, (unit, planar, groups) in zip(self._cameras, self._rays, strict=True):
        frame = self._cast(data, cam, unit, planar, groups)
        self.depth[cam.cam_id][env, :, :, 0] = torch.from_numpy(frame)

  def _cast(
    self,
    data: mujoco.MjData,
    cam: DepthCamera,
    unit: np.ndarray,
    planar: np.ndarray,
    groups: np.ndarray,
  ) -> np.ndarray:
    rotation = data.cam_xmat[cam.cam_id].reshape(3, 3)  # columns: camera axes
    directions = np.ascontiguousarray(unit @ rotation.T).reshape(-1)
    nray = unit.shape[0]
    dist = np.empty(nray)
    geom = np.empty(nray, dtype=np.int32)
    mujoco.mj_multiRay(
      self._model,
      data,
      data.cam_xpos[cam.cam_id].copy(),
      directions,
      groups,
      1,
      -1,
      geom,
      dist,
      None,
      nray,
      RAY_CUTOFF_M,
    )
    depth = np.where(geom >= 0, dist * planar, 0.0)
    return depth.astype(np.float32).reshape(cam.height, cam.width)

  def close(self) -> None:
    self._pool.shutdown(wait=False)
