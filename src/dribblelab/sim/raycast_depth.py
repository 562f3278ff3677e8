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

BLOCK = 4
"""Pixel blocks of this side share one culling test (the image sides divide by it)."""
RAY_CUTOFF_M = 100.0
"""Bounded geoms farther than this are ignored (far beyond any depth the task clips
to); as in MuJoCo's ray casting, the cutoff does not apply to infinite planes."""


@dataclass
class DepthCamera:
  """One camera to render: its MuJoCo id, image size and geom groups."""

  cam_id: int
  height: int
  width: int
  geom_groups: tuple[int, ...]


def focal_px(height: int, fovy_deg: float) -> float:
  """Focal length in pixels of an image ``height`` pixels tall under ``fovy_deg``."""
  return 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)


def pixel_rays(
  height: int, width: int, fovy_deg: float
) -> tuple[np.ndarray, np.ndarray]:
  """Unit ray directions through pixel centres in the camera frame ``[H*W, 3]``
  (MuJoCo cameras look along -z, image y up), and for each ray the factor that
  turns a distance along it into planar depth."""
  focal = focal_px(height, fovy_deg)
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
    groups0 = self._rays[0][2] if self._rays else np.ones(mujoco.mjNGROUP, np.uint8)
    self._planes_ids = self._plane_geoms(groups0)
    self._coarse: dict[tuple[int, int, int], tuple[np.ndarray, float]] = {}
    self._bounded: dict[bytes, np.ndarray | None] = {}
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
    """One frame. Every ray is first met with the ground planes analytically;
    MuJoCo's ray casting then runs only on the rays that pass near some other geom
    (inside the image box of its bounding sphere), which is where it could hit
    anything else. Most of a frame is ground or sky, and ``mj_multiRay`` tests
    every ray against every geom, so this gives the same image several times
    faster."""
    origin = data.cam_xpos[cam.cam_id].copy()
    rotation = data.cam_xmat[cam.cam_id].reshape(3, 3)  # columns: camera axes
    dist = self._planes(data, origin, rotation, unit)
    near = self._near_geoms(data, cam, origin, rotation, groups)
    if near.any():
      rays = np.flatnonzero(near.reshape(-1))
      subset = np.ascontiguousarray(unit[rays] @ rotation.T).reshape(-1)
      hit = np.empty(rays.size)
      geom = np.empty(rays.size, dtype=np.int32)
      mujoco.mj_multiRay(
        self._model,
        data,
        origin,
        subset,
        groups,
        1,
        -1,
        geom,
        hit,
        None,
        rays.size,
        RAY_CUTOFF_M,
      )
      dist[rays] = np.where(geom >= 0, hit, np.inf)
    depth = np.where(np.isfinite(dist), dist * planar, 0.0)
    return depth.astype(np.float32).reshape(cam.height, cam.width)

  def _planes(
    self,
    data: mujoco.MjData,
    origin: np.ndarray,
    rotation: np.ndarray,
    unit: np.ndarray,
  ) -> np.ndarray:
    """Distance along each ray (``unit``, camera frame) to the nearest infinite
    plane geom seen from its front side, as MuJoCo's ray casting does; inf where
    none is hit."""
    dist = np.full(unit.shape[0], np.inf)
    for g in self._planes_ids:
      normal = data.geom_xmat[g].reshape(3, 3)[:, 2]
      facing = unit @ (rotation.T @ normal)  # < 0: the ray meets the front side
      height = float(normal @ (origin - data.geom_xpos[g]))
      if height <= 0.0:
        continue  # the camera is behind the plane: it sees none of it
      with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(facing < 0.0, -height / facing, np.inf)
      np.minimum(dist, t, out=dist)
    return dist

  def _plane_geoms(self, groups: np.ndarray) -> list[int]:
    model = self._model
    return [
      g
      for g in range(model.ngeom)
      if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE
      and groups[model.geom_group[g]]
      and not model.geom_size[g, :2].any()
    ]

  def _near_geoms(
    self,
    data: mujoco.MjData,
    cam: DepthCamera,
    origin: np.ndarray,
    rotation: np.ndarray,
    groups: np.ndarray,
  ) -> np.ndarray:
    """[H, W] True for pixels whose ray may hit a geom other than an infinite
    plane.

    A ray from outside a geom's bounding sphere (centre c, radius r) can hit it
    only within the angle asin(r / |c|) of c. That is tested on one ray per
    ``BLOCK`` x ``BLOCK`` block of pixels, with the angle widened by the most a
    pixel's ray in the block can deviate from the block's, so the mask never
    misses a pixel that MuJoCo's ray casting would hit.
    """
    coarse, widen = self._coarse_rays(cam)
    everywhere = np.ones((cam.height, cam.width), dtype=bool)
    key = groups.tobytes()
    if key not in self._bounded:
      self._bounded[key] = self._bounded_geoms(groups)
    geoms = self._bounded[key]
    if geoms is None:
      return everywhere  # a finite plane or an unbounded geom: cast every ray
    radius = self._model.geom_rbound[geoms]  # [G]
    centre = (data.geom_xpos[geoms] - origin) @ rotation  # [G, 3] camera frame
    distance = np.linalg.norm(centre, axis=-1)
    if np.any(distance <= radius):
      return everywhere  # the camera is inside a bounding sphere
    reach = np.arcsin(radius / distance) + widen
    if np.any(reach >= math.pi):
      return everywhere
    cosine = coarse @ (centre / distance[:, None]).T  # [blocks, G]
    hits = np.any(cosine >= np.cos(reach), axis=-1)
    blocks = hits.reshape(cam.height // BLOCK, cam.width // BLOCK)
    return np.repeat(np.repeat(blocks, BLOCK, axis=0), BLOCK, axis=1)

  def _bounded_geoms(self, groups: np.ndarray) -> np.ndarray | None:
    """Ids of the rendered geoms other than infinite planes; None if one of them
    has no bounding sphere to cull with."""
    model = self._model
    ids = [
      g
      for g in range(model.ngeom)
      if groups[model.geom_group[g]] and g not in self._planes_ids
    ]
    for g in ids:
      if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE or model.geom_rbound[g] <= 0:
        return None
    return np.array(ids, dtype=np.int64)

  def _coarse_rays(self, cam: DepthCamera) -> tuple[np.ndarray, float]:
    """Unit rays through the centres of the pixel blocks (camera frame), and the
    largest angle between a block's ray and the ray of any pixel in it."""
    key = (cam.height, cam.width, cam.cam_id)
    if key not in self._coarse:
      fovy = float(self._model.cam_fovy[cam.cam_id])
      # The pixel centres of an image BLOCK times coarser are the block centres.
      rays, _ = pixel_rays(cam.height // BLOCK, cam.width // BLOCK, fovy)
      # A pixel centre lies at most (BLOCK - 1) / 2 pixels from the block's centre
      # along each axis, and one pixel subtends at most 1 / focal radians.
      focal = focal_px(cam.height, fovy)
      widen = math.sqrt(2.0) * 0.5 * (BLOCK - 1) / focal * 1.01
      self._coarse[key] = (rays, widen)
    return self._coarse[key]

  def close(self) -> None:
    self._pool.shutdown(wait=False)
