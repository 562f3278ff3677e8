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
from dataclasses import dataclass, replace

import mujoco
import numpy as np
import torch

from dribblelab.sim.raycast_kernels import near_mask, plane_depth

BLOCK = 4
"""Pixel blocks of this side share one culling test, on images whose sides divide
by it; others (a camera rendered at half resolution, 54 x 96) use the largest side
that divides both (``cone_block``)."""
ENVS_PER_PASS = 16
"""Envs whose frames one vectorised pass computes: few enough that their float64
images (166 kB each) stay in the cache between numpy's passes over them."""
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
  stride: int = 1
  """> 1: one ray through the centre of each ``stride`` x ``stride`` block of
  pixels, its depth given to the whole block (the image of a camera with the same
  field of view and 1 / ``stride`` the resolution, upsampled to nearest): a
  ``stride``-squared share of the rays, in frames of the same size."""

  def cast(self) -> DepthCamera:
    """The camera whose pixels the rays go through: this one at 1 / ``stride``
    of its resolution."""
    if self.height % self.stride or self.width % self.stride:
      raise ValueError(
        f"a depth stride of {self.stride} does not divide the camera's "
        f"{self.height} x {self.width} pixels."
      )
    return replace(
      self, height=self.height // self.stride, width=self.width // self.stride, stride=1
    )


def focal_px(height: int, fovy_deg: float) -> float:
  """Focal length in pixels of an image ``height`` pixels tall under ``fovy_deg``."""
  return 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)


def cone_block(height: int, width: int) -> int:
  """Side of the pixel blocks that share one cone test on a ``height`` x ``width``
  image: ``BLOCK``, or the largest smaller power of two dividing both sides."""
  block = BLOCK
  while height % block or width % block:
    block //= 2
  return block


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


@dataclass
class CullShapes:
  """What the culling tests a list of geoms by, in each geom's own frame: spheres
  whose union holds it (a sphere itself, a chain along a capsule's or cylinder's
  axis, else its bounding sphere), or for a box its eight corners. ``*_owner``:
  the geom's index in the list."""

  sphere_owner: np.ndarray
  sphere_offset: np.ndarray
  sphere_radius: np.ndarray
  box_owner: np.ndarray
  box_corners: np.ndarray
  """[boxes, 8, 3] corner offsets."""


BOX_EDGES = np.array(
  [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
)
"""The 12 edges of a box whose corner c has signs (bit 2, bit 1, bit 0) of c."""


def cull_shapes(model: mujoco.MjModel, geom_ids: list[int]) -> CullShapes:
  """The shapes of ``geom_ids``. A capsule of radius r is covered by spheres at
  most r apart along its axis, from end to end: a point within r of the axis lies
  within r of the axis point beside it, that point within r / 2 of a chain sphere's
  centre, so spheres of radius r sqrt(5) / 2 hold the capsule; a cylinder lies
  inside the capsule of its radius and length."""
  owner, offset, radius, box_owner, corners = [], [], [], [], []
  signs = np.array([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(8)]) * 2 - 1
  for index, g in enumerate(geom_ids):
    kind, size = model.geom_type[g], model.geom_size[g]
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
      box_owner.append(index)
      corners.append(signs * size[:3])
      continue
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
      chain = [((0.0, 0.0, 0.0), size[0])]
    elif kind in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER):
      r, half = size[0], size[1]
      gaps = max(1, math.ceil(2.0 * half / r))
      chain = [
        ((0.0, 0.0, z), r * math.sqrt(1.0 + (2.0 * half / gaps / r) ** 2 / 4.0))
        for z in np.linspace(-half, half, gaps + 1)
      ]
    else:
      chain = [((0.0, 0.0, 0.0), model.geom_rbound[g])]
    for centre, r in chain:
      owner.append(index)
      offset.append(centre)
      radius.append(r)
  return CullShapes(
    sphere_owner=np.array(owner, dtype=np.int64),
    sphere_offset=np.array(offset, dtype=np.float64).reshape(-1, 3),
    sphere_radius=np.array(radius, dtype=np.float64),
    box_owner=np.array(box_owner, dtype=np.int64),
    box_corners=np.array(corners, dtype=np.float64).reshape(-1, 8, 3),
  )


class RaycastDepthRenderer:
  """Renders every depth camera of every env from the envs' ``qpos`` and mocap poses."""

  def __init__(
    self, model: mujoco.MjModel, cameras: list[DepthCamera], num_envs: int, threads: int
  ) -> None:
    self._model = model
    self._cameras = cameras
    self._cast = [cam.cast() for cam in cameras]
    self.num_envs = num_envs
    self._threads = max(1, min(threads, num_envs))
    self._pool = ThreadPoolExecutor(self._threads, thread_name_prefix="depth")
    self._datas = [mujoco.MjData(model) for _ in range(self._threads)]
    self._rays = []
    for cam in self._cast:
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
    self._shapes: dict[bytes, CullShapes] = {}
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
    """Render the consecutive envs ``env_ids`` with one ``MjData``, in passes of
    ``ENVS_PER_PASS``."""
    for start in range(0, env_ids.size, ENVS_PER_PASS):
      ids = env_ids[start : start + ENVS_PER_PASS]
      self._render_pass(data, ids, qpos, mocap_pos, mocap_quat)

  def _render_pass(
    self,
    data: mujoco.MjData,
    env_ids: np.ndarray,
    qpos: np.ndarray,
    mocap_pos: np.ndarray,
    mocap_quat: np.ndarray,
  ) -> None:
    """One pass over a few envs. Every ray is first met with the ground planes
    analytically; MuJoCo's ray casting then runs only on the rays that pass near
    some other geom (``_near_geoms``), where it could hit anything else. Most of a
    frame is ground or sky, and ``mj_multiRay`` tests every ray against every
    geom, so this gives the same image several times faster. The planes' depth
    and the mask are compiled (``raycast_kernels``) and run over the pass's frames
    without the GIL; only the ray casting, which needs each env's kinematics in
    ``data``, runs env by env."""
    lo, hi = int(env_ids[0]), int(env_ids[-1]) + 1
    assert hi - lo == env_ids.size, "envs are rendered in consecutive chunks"
    poses = [self._posed(data, env, qpos, mocap_pos, mocap_quat) for env in env_ids]
    for full, cam, (unit, planar, groups) in zip(
      self._cameras, self._cast, self._rays, strict=True
    ):
      origins = np.stack([self._camera_pose(d, cam)[0] for d in poses])  # [N, 3]
      rotations = np.stack([self._camera_pose(d, cam)[1] for d in poses])  # [N, 3, 3]
      depth = self._plane_depth(cam, poses, origins, rotations)  # [N, H*W]
      near = self._near_geoms(cam, poses, origins, rotations, groups)  # [N, H*W]
      for row, env in enumerate(env_ids):
        if not near[row].any():
          continue
        self._set_state(data, env, qpos, mocap_pos, mocap_quat)
        rays = np.flatnonzero(near[row])
        hit, geom = self._multi_ray(
          data, origins[row], rotations[row], unit[rays], groups
        )
        depth[row, rays] = np.where(geom >= 0, hit * planar[rays], 0.0)
      # Each cast pixel fills its stride x stride block of the frame (a view, so
      # the write lands in the frames mjlab reads).
      stride = full.stride
      frames = self.depth[full.cam_id][lo:hi].view(
        hi - lo, cam.height, stride, cam.width, stride
      )
      np.copyto(
        frames.numpy(),
        depth.reshape(hi - lo, cam.height, 1, cam.width, 1),
        casting="same_kind",
      )

  def _set_state(
    self,
    data: mujoco.MjData,
    env: int,
    qpos: np.ndarray,
    mocap_pos: np.ndarray,
    mocap_quat: np.ndarray,
  ) -> None:
    """Put env ``env``'s kinematics (geom and camera poses) into ``data``."""
    data.qpos[:] = qpos[env]
    if self._model.nmocap:
      data.mocap_pos[:] = mocap_pos[env]
      data.mocap_quat[:] = mocap_quat[env]
    mujoco.mj_kinematics(self._model, data)
    mujoco.mj_camlight(self._model, data)

  def _posed(
    self,
    data: mujoco.MjData,
    env: int,
    qpos: np.ndarray,
    mocap_pos: np.ndarray,
    mocap_quat: np.ndarray,
  ) -> dict[str, np.ndarray]:
    """The poses the vectorised steps read from env ``env``: cameras, geoms."""
    self._set_state(data, env, qpos, mocap_pos, mocap_quat)
    return {
      "cam_xpos": data.cam_xpos.copy(),
      "cam_xmat": data.cam_xmat.copy(),
      "geom_xpos": data.geom_xpos.copy(),
      "geom_xmat": data.geom_xmat.copy(),
    }

  @staticmethod
  def _camera_pose(
    pose: dict[str, np.ndarray], cam: DepthCamera
  ) -> tuple[np.ndarray, np.ndarray]:
    """Camera position and rotation (columns: camera axes in the world)."""
    return pose["cam_xpos"][cam.cam_id], pose["cam_xmat"][cam.cam_id].reshape(3, 3)

  def _multi_ray(
    self,
    data: mujoco.MjData,
    origin: np.ndarray,
    rotation: np.ndarray,
    unit: np.ndarray,
    groups: np.ndarray,
  ) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo's ray casting of the camera-frame rays ``unit`` [R, 3]: distance
    along each ray and the geom hit (-1: none)."""
    # @, not einsum: a product this small (at most 20,736 x 3 x 3) stays under
    # OpenBLAS's threading threshold, so it runs on the calling thread, and the
    # renderer is 2-4% faster for it (session 19, docs/benchmarks.md).
    directions = (unit @ rotation.T).reshape(-1)
    hit = np.empty(unit.shape[0])
    geom = np.empty(unit.shape[0], dtype=np.int32)
    mujoco.mj_multiRay(
      self._model,
      data,
      np.ascontiguousarray(origin),
      directions,
      groups,
      1,
      -1,
      geom,
      hit,
      None,
      unit.shape[0],
      RAY_CUTOFF_M,
    )
    return hit, geom

  def _plane_depth(
    self,
    cam: DepthCamera,
    poses: list[dict[str, np.ndarray]],
    origins: np.ndarray,
    rotations: np.ndarray,
  ) -> np.ndarray:
    """Planar depth [N, H*W] of the nearest infinite plane geom seen from its front
    side, as MuJoCo's ray casting meets it; 0 where a ray meets none (the sky).

    The ray through pixel (u, v) runs along R (u, v, -1) in the world, so it meets
    the plane n . x = n . p at planar depth -h / (a u + b v - c), with h the
    camera's height above the plane and (a, b, c) = R^T n: a denominator that is a
    column term plus a row term, computed in float64 on the [N, H, W] grid
    (compiled: ``raycast_kernels.plane_depth``)."""
    focal = focal_px(cam.height, float(self._model.cam_fovy[cam.cam_id]))
    u = (np.arange(cam.width) + 0.5 - 0.5 * cam.width) / focal  # [W]
    v = -(np.arange(cam.height) + 0.5 - 0.5 * cam.height) / focal  # [H]
    depth = np.zeros((origins.shape[0], cam.height, cam.width))
    for g in self._planes_ids:
      normals = np.stack([pose["geom_xmat"][g].reshape(3, 3)[:, 2] for pose in poses])
      centres = np.stack([pose["geom_xpos"][g] for pose in poses])
      plane_depth(depth, normals, centres, origins, rotations, u, v)
    return depth.reshape(origins.shape[0], -1)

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
    cam: DepthCamera,
    poses: list[dict[str, np.ndarray]],
    origins: np.ndarray,
    rotations: np.ndarray,
    groups: np.ndarray,
  ) -> np.ndarray:
    """[N, H*W] True for pixels whose ray may hit a geom other than an infinite
    plane: the union of the pixel rectangles that hold the image of each of the
    geoms' culling shapes (``cull_shapes``), each with a pixel of margin on every
    side for the rounding of its edges."""
    count = origins.shape[0]
    key = groups.tobytes()
    if key not in self._bounded:
      self._bounded[key] = self._bounded_geoms(groups)
    geoms = self._bounded[key]
    if geoms is None:  # a finite plane or an unbounded geom: cast every ray
      return np.ones((count, cam.height * cam.width), dtype=bool)
    shapes = self._shapes[key]
    xpos = np.stack([pose["geom_xpos"][geoms] for pose in poses])  # [N, G, 3]
    xmat = np.stack([pose["geom_xmat"][geoms] for pose in poses]).reshape(
      count, -1, 3, 3
    )
    focal = focal_px(cam.height, float(self._model.cam_fovy[cam.cam_id]))
    coarse, widen = self._coarse_rays(cam)
    mask = np.zeros((count, cam.height, cam.width), dtype=bool)
    near_mask(
      mask,
      xpos,
      xmat,
      origins,
      rotations,
      shapes.sphere_owner,
      shapes.sphere_offset,
      shapes.sphere_radius,
      shapes.box_owner,
      shapes.box_corners,
      BOX_EDGES,
      focal,
      coarse,
      widen,
      cone_block(cam.height, cam.width),
    )
    return mask.reshape(count, -1)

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
    self._shapes[groups.tobytes()] = cull_shapes(model, ids)
    return np.array(ids, dtype=np.int64)

  def _coarse_rays(self, cam: DepthCamera) -> tuple[np.ndarray, float]:
    """Unit rays through the centres of the pixel blocks (camera frame), and the
    largest angle between a block's ray and the ray of any pixel in it."""
    key = (cam.height, cam.width, cam.cam_id)
    if key not in self._coarse:
      fovy = float(self._model.cam_fovy[cam.cam_id])
      block = cone_block(cam.height, cam.width)
      # The pixel centres of an image ``block`` times coarser are the block centres.
      rays, _ = pixel_rays(cam.height // block, cam.width // block, fovy)
      # A pixel centre lies at most (block - 1) / 2 pixels from the block's centre
      # along each axis, and one pixel subtends at most 1 / focal radians.
      focal = focal_px(cam.height, fovy)
      widen = math.sqrt(2.0) * 0.5 * (block - 1) / focal * 1.01
      self._coarse[key] = (rays, widen)
    return self._coarse[key]

  def close(self) -> None:
    self._pool.shutdown(wait=False)
