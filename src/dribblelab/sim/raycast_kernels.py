"""The depth renderer's per-frame geometry, compiled (numba): the ground planes'
depth and the mask of the pixels whose ray may hit some other geom.

These are the parts of :class:`raycast_depth.RaycastDepthRenderer` that are not
MuJoCo's ray casting itself. Written with numpy they cost about two thirds of a
frame at full resolution (issue 28, session 18's profile), in calls over arrays of
a few thousand values that hold the GIL; compiled, each frame is one pass that
releases it, so the renderer's threads run side by side. The geometry is the
numpy version's, value for value (its docstrings there); MuJoCo's ``mj_multiRay``
still casts every ray that may hit anything but the ground.
"""

from __future__ import annotations

import math

import numba
import numpy as np

NEAR_M = 1e-9
"""Boxes are cut at this distance ahead of the camera before they are projected."""

_COMPILE = dict(nogil=True, cache=True, fastmath=False, error_model="numpy")


@numba.njit(**_COMPILE)
def _span(low: float, high: float, size: int) -> tuple[int, int]:
  """First and one-past-last pixel index along an axis of ``size`` pixels whose
  centres lie between ``low`` and ``high``, a pixel of margin on each side."""
  first = np.ceil(low) - 1.0  # float, as numpy's (math.ceil would be an int)
  last = np.floor(high) + 2.0
  # nan -> 0 and clipped into the image, as numpy's nan_to_num then clip.
  first = 0.0 if math.isnan(first) else min(max(first, 0.0), float(size))
  last = 0.0 if math.isnan(last) else min(max(last, 0.0), float(size))
  return int(first), int(last)


@numba.njit(**_COMPILE)
def _fill(mask: np.ndarray, r0: int, r1: int, c0: int, c1: int) -> None:
  if r0 < r1 and c0 < c1:
    mask[r0:r1, c0:c1] = True


@numba.njit(**_COMPILE)
def _tangent(lateral: float, ahead: float, radius: float, focal: float, size: int):
  """The pixel span, along one axis, between the planes through the camera tangent
  to a sphere wholly in front of it."""
  bearing = math.atan2(lateral, ahead)
  half = math.asin(min(radius / math.hypot(lateral, ahead), 1.0))
  low = math.tan(bearing - half) * focal + 0.5 * size - 0.5
  high = math.tan(bearing + half) * focal + 0.5 * size - 0.5
  return _span(low, high, size)


@numba.njit(**_COMPILE)
def near_mask(
  mask: np.ndarray,
  xpos: np.ndarray,
  xmat: np.ndarray,
  origins: np.ndarray,
  rotations: np.ndarray,
  sphere_owner: np.ndarray,
  sphere_offset: np.ndarray,
  sphere_radius: np.ndarray,
  box_owner: np.ndarray,
  box_corners: np.ndarray,
  box_edges: np.ndarray,
  focal: float,
  coarse: np.ndarray,
  widen: float,
  block: int,
) -> None:
  """Set ``mask`` [N, H, W] True where a ray may hit one of the geoms (``xpos``
  [N, G, 3], ``xmat`` [N, G, 3, 3]) through their culling shapes: a sphere wholly
  in front by its tangent rectangle, one across the camera's plane by its cone on
  the ``block``-sided blocks (``coarse`` [K, 3] their rays, ``widen`` the widening
  of the cone), a box by the rectangle of its corners and its edges' crossings of
  the plane ``NEAR_M`` ahead. Cameras at ``origins`` [N, 3], their rotations
  [N, 3, 3] (columns: camera axes in the world; the camera looks along -z)."""
  count, height, width = mask.shape
  blocks_per_row = width // block
  world = np.empty(3)
  local = np.empty((8, 3))  # points in the camera frame
  for n in range(count):
    frame = mask[n]
    for s in range(sphere_owner.shape[0]):
      _to_camera(
        world,
        local,
        0,
        xpos[n, sphere_owner[s]],
        xmat[n, sphere_owner[s]],
        sphere_offset[s],
        origins[n],
        rotations[n],
      )
      r = sphere_radius[s]
      x, y, z = local[0, 0], local[0, 1], local[0, 2]
      ahead = -z
      if ahead > r * (1.0 + 1e-9) + 1e-9:
        c0, c1 = _tangent(x, ahead, r, focal, width)
        r0, r1 = _tangent(-y, ahead, r, focal, height)  # image rows run down
        _fill(frame, r0, r1, c0, c1)
      elif ahead >= -r:
        distance = math.sqrt(x * x + y * y + z * z)
        if distance <= r:
          frame[:, :] = True  # the camera is inside it
          continue
        reach = math.asin(min(r / distance, 1.0)) + widen
        if reach >= math.pi:
          frame[:, :] = True
          continue
        threshold = math.cos(reach)
        ux, uy, uz = x / distance, y / distance, z / distance
        for b in range(coarse.shape[0]):
          if coarse[b, 0] * ux + coarse[b, 1] * uy + coarse[b, 2] * uz >= threshold:
            row, col = (b // blocks_per_row) * block, (b % blocks_per_row) * block
            frame[row : row + block, col : col + block] = True
    for i in range(box_owner.shape[0]):
      g = box_owner[i]
      for c in range(8):
        _to_camera(
          world,
          local,
          c,
          xpos[n, g],
          xmat[n, g],
          box_corners[i, c],
          origins[n],
          rotations[n],
        )
      row_low, row_high = math.inf, -math.inf
      col_low, col_high = math.inf, -math.inf
      seen = False
      for c in range(8 + box_edges.shape[0]):
        if c < 8:
          depth = -local[c, 2]
          if not depth > NEAR_M:
            continue
          lx, ly = local[c, 0], local[c, 1]
        else:
          a, b = box_edges[c - 8, 0], box_edges[c - 8, 1]
          za, zb = -local[a, 2], -local[b, 2]
          if (za > NEAR_M) == (zb > NEAR_M):
            continue
          share = (NEAR_M - za) / (zb - za)
          lx = local[a, 0] + share * (local[b, 0] - local[a, 0])
          ly = local[a, 1] + share * (local[b, 1] - local[a, 1])
          depth = NEAR_M
        seen = True
        col = lx / depth * focal + 0.5 * width - 0.5
        row = -ly / depth * focal + 0.5 * height - 0.5
        row_low, row_high = min(row_low, row), max(row_high, row)
        col_low, col_high = min(col_low, col), max(col_high, col)
      if seen:
        r0, r1 = _span(row_low, row_high, height)
        c0, c1 = _span(col_low, col_high, width)
        _fill(frame, r0, r1, c0, c1)


@numba.njit(**_COMPILE)
def _to_camera(
  world: np.ndarray,
  local: np.ndarray,
  slot: int,
  xpos: np.ndarray,
  xmat: np.ndarray,
  offset: np.ndarray,
  origin: np.ndarray,
  rotation: np.ndarray,
) -> None:
  """``local[slot]`` = R^T (x - origin) for the point x at ``offset`` in a geom's
  frame (``xpos``, ``xmat`` [3, 3]), in the numpy version's order of operations."""
  for j in range(3):
    value = 0.0
    for k in range(3):
      value += xmat[j, k] * offset[k]
    world[j] = xpos[j] + value
  for j in range(3):
    value = 0.0
    for k in range(3):
      value += (world[k] - origin[k]) * rotation[k, j]
    local[slot, j] = value


@numba.njit(**_COMPILE)
def plane_depth(
  depth: np.ndarray,
  normals: np.ndarray,
  centres: np.ndarray,
  origins: np.ndarray,
  rotations: np.ndarray,
  u: np.ndarray,
  v: np.ndarray,
) -> None:
  """Planar depth [N, H, W] of an infinite plane (unit ``normals`` [N, 3] through
  ``centres`` [N, 3]) seen from its front side, kept where it is nearer than what
  ``depth`` holds (0: nothing yet); the ray through pixel (u, v) runs along
  R (u, v, -1) and meets the plane at planar depth -h / (a u + b v - c), with h the
  camera's height above it and (a, b, c) = R^T n."""
  count, height, width = depth.shape
  for n in range(count):
    h = 0.0
    for k in range(3):
      h += normals[n, k] * (origins[n, k] - centres[n, k])
    if h <= 0.0:
      continue  # a camera behind the plane sees none of it
    a = b = c = 0.0
    for k in range(3):
      a += rotations[n, k, 0] * normals[n, k]
      b += rotations[n, k, 1] * normals[n, k]
      c += rotations[n, k, 2] * normals[n, k]
    for i in range(height):
      row = b * v[i] - c
      for j in range(width):
        t = -h / (a * u[j] + row)
        # Positive exactly where the ray meets the front side; else the sky.
        if t > 0.0 and (depth[n, i, j] == 0.0 or t < depth[n, i, j]):
          depth[n, i, j] = t
