"""mjlab's ``Simulation`` stepped by MuJoCo's C engine through mjbatch, for CPUs.

MuJoCo Warp on a CPU costs about 126 ms for one ``forward()`` of 256 worlds; MuJoCo C
on mjbatch's thread pool does the same in about 12 ms (docs/benchmarks.md). This
class keeps mjlab's Warp ``Simulation`` as the *storage* every manager, entity and
sensor already reads and writes (torch views of its Warp arrays), and replaces the
three physics calls, ``step``, ``forward`` and ``reset``, by mjbatch calls:

1. before a call, the input fields mjlab writes (ctrl, qpos, qvel, applied forces,
   mocap poses, randomised model fields) are copied into mjbatch's bound arrays;
2. mjbatch runs the call on every simulation, the GIL released;
3. after it, every field mjlab reads is copied back into the Warp arrays.

mjbatch copies an input into a simulation only where it changed since it last wrote
it, so a field mjlab did not touch keeps the simulation's float64 value, and each
simulation keeps its own MuJoCo state between calls, constraint warm start
included. Derived fields after ``step`` lag ``qpos`` by one substep, as with
``mj_step`` and with Warp; ``forward`` and ``reset`` leave them current.

Warp's kernels are never launched here, so no Warp kernel is compiled either.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable
from typing import ParamSpec, TypeVar

import numpy as np
import torch
from mjbatch import Batch
from mjlab.sim.sim import Simulation

from dribblelab.sim.raycast_depth import DepthCamera, RaycastDepthRenderer

INPUT_FIELDS = (
  "qpos",
  "qvel",
  "act",
  "ctrl",
  "qfrc_applied",
  "xfrc_applied",
  "mocap_pos",
  "mocap_quat",
)
"""The mjtState fields mjlab writes between physics calls."""

OUTPUT_FIELDS = (
  "qacc",
  "xpos",
  "xquat",
  "xmat",
  "xipos",
  "ximat",
  "cvel",
  "subtree_com",
  "site_xpos",
  "site_xmat",
  "geom_xpos",
  "geom_xmat",
  "cam_xpos",
  "cam_xmat",
  "actuator_force",
  "qfrc_actuator",
  "sensordata",
  "ten_length",
  "ten_velocity",
)
"""Derived fields that mjlab's entities, sensors and our terms read."""

_P = ParamSpec("_P")
_R = TypeVar("_R")


def physics_threads() -> int:
  """Threads for mjbatch's pool: every core this process may use."""
  return max(1, len(os.sched_getaffinity(0)))


class _FieldPair:
  """One field seen twice: the Warp array mjlab uses and mjbatch's bound array."""

  def __init__(self, name: str, warp_view: torch.Tensor, bound: np.ndarray) -> None:
    self.name = name
    self.warp = warp_view
    # mjbatch binds matrices as [N, n, 9]; mjlab's Warp arrays are [N, n, 3, 3].
    self.bound = torch.from_numpy(bound).view(warp_view.shape)

  def push(self) -> None:
    self.bound.copy_(self.warp)

  def pull(self) -> None:
    self.warp.copy_(self.bound)


class MujocoCSimulation(Simulation):
  """mjlab's simulation with physics by MuJoCo C (mjbatch) instead of Warp."""

  backend = "mujoco"
  _warp_cameras = False
  _depth: RaycastDepthRenderer | None = None

  def __init__(self, num_envs: int, cfg, model=None, device: str = "cpu", **kwargs):
    if not str(device).startswith("cpu"):
      raise ValueError(
        f"the MuJoCo C backend runs on the CPU, but the env asked for {device}: use "
        "--sim warp on a GPU."
      )
    super().__init__(num_envs, cfg, model, device, **kwargs)

    template = self._mj_model
    # No bounding-volume visualisation is needed and building it costs time.
    template.vis.global_.bvactive = 0
    self._batch = Batch(template, num_sims=num_envs, num_threads=physics_threads())
    self._inputs = self._pairs(INPUT_FIELDS)
    self._outputs = self._pairs(OUTPUT_FIELDS)
    self._model_inputs: list[_FieldPair] = []
    self.timings = dict.fromkeys(("physics", "forward", "reset", "sync", "render"), 0.0)
    """Seconds spent per phase since construction, for `dribble bench`."""
    self.reset()

  def _pairs(self, names: tuple[str, ...]) -> list[_FieldPair]:
    pairs = []
    for name in names:
      warp_view = getattr(self.data, name)
      if warp_view.numel() == 0:
        continue
      bound = self._batch.bind(name, np.float32)
      pairs.append(_FieldPair(name, warp_view._tensor, bound))
    return pairs

  # Model fields randomised per env by events live in Warp's model arrays; mjbatch
  # applies its own per-simulation copies before every call.
  def expand_model_fields(self, fields: tuple[str, ...]) -> None:
    super().expand_model_fields(fields)
    for name in fields:
      warp_view = getattr(self.model, name)._tensor
      expanded = self._batch.expand(name)
      self._model_inputs.append(_FieldPair(name, warp_view, expanded))

  def recompute_constants(self, level) -> None:
    self._push()
    self._batch.set_const()
    for pair in self._model_inputs:
      pair.pull()

  def create_graph(self) -> None:
    # CUDA graphs do not exist on this path.
    self.step_graph = self.forward_graph = self.reset_graph = None
    self.sense_graph = None

  def _push(self) -> None:
    start = time.perf_counter()
    for pair in self._model_inputs:
      pair.push()
    for pair in self._inputs:
      pair.push()
    self.timings["sync"] += time.perf_counter() - start

  def _pull(self) -> None:
    start = time.perf_counter()
    for pair in self._inputs:
      pair.pull()
    for pair in self._outputs:
      pair.pull()
    self.timings["sync"] += time.perf_counter() - start

  def _timed(self, phase: str, call, *args) -> None:
    start = time.perf_counter()
    call(*args)
    self.timings[phase] += time.perf_counter() - start

  def step(self) -> None:
    self._push()
    self._timed("physics", self._batch.step)
    self._pull()

  def forward(self) -> None:
    self._push()
    self._timed("forward", self._batch.forward)
    self._pull()

  def reset(self, env_ids: torch.Tensor | None = None) -> None:
    # Pending writes of the envs that stay are applied later, at the next call;
    # mjbatch applies a reset env's pending writes on top of its reset state, so
    # push nothing now and let the reset state win.
    ids = None
    if env_ids is not None:
      ids = np.sort(np.unique(torch.as_tensor(env_ids).cpu().numpy())).astype(np.int64)
      if ids.size == 0:
        return
    self._timed("reset", self._batch.reset, ids)
    self._pull_rows(ids)

  # Sensing. Depth comes from MuJoCo's ray casting on the CPU; RGB and segmentation
  # (the chase camera of videos) still come from Warp's renderer, which reads the
  # kinematics this class keeps current in Warp's arrays. Warp renders every camera
  # of every env, one thread, a few tenths of a second per frame here: so it renders
  # only when a frame is read, once per sense, unless raycast sensors (whose
  # buffers Warp fills) need it every step.
  def set_sensor_context(self, ctx) -> None:
    super().set_sensor_context(ctx)
    depth_sensors = [s for s in ctx.camera_sensors if "depth" in s.cfg.data_types]
    self._warp_cameras = any(
      set(s.cfg.data_types) - {"depth"} for s in ctx.camera_sensors
    )
    self._warp_every_step = bool(ctx.raycast_sensors)
    self._warp_frames_stale = False
    self._depth = None
    if depth_sensors:
      cameras = [
        DepthCamera(
          cam_id=s.camera_idx,
          height=s.cfg.height,
          width=s.cfg.width,
          geom_groups=tuple(s.cfg.enabled_geom_groups),
          # The head camera's config carries it (tasks.dribble.env_cfg).
          stride=getattr(s.cfg, "render_stride", 1),
        )
        for s in depth_sensors
      ]
      self._depth = RaycastDepthRenderer(
        self._mj_model, cameras, self.num_envs, physics_threads()
      )
    served = _CSensorContext(ctx, self._depth, self._render_warp_frames)
    for sensor in ctx.camera_sensors:
      sensor.set_context(served)

  def sense(self) -> None:
    ctx = self._sensor_context
    if ctx is None:
      return
    if self._warp_every_step:
      super().sense()
    else:
      self._warp_frames_stale = self._warp_cameras
    if self._depth is not None:
      self._timed(
        "render",
        self._depth.render,
        self._bound("qpos"),
        self._bound("mocap_pos"),
        self._bound("mocap_quat"),
      )
    for sensor in ctx.camera_sensors:
      sensor._invalidate_cache()

  def _render_warp_frames(self) -> None:
    """Warp's RGB and segmentation frames of the state at the last sense."""
    if self._warp_frames_stale:
      self._warp_frames_stale = False
      self._timed("render", super().sense)

  def _bound(self, name: str) -> np.ndarray:
    for pair in self._inputs:
      if pair.name == name:
        return pair.bound.numpy()
    return np.zeros((self.num_envs, 0), dtype=np.float32)

  def _pull_rows(self, ids: np.ndarray | None) -> None:
    if ids is None:
      self._pull()
      return
    rows = torch.from_numpy(ids)
    for pair in (*self._inputs, *self._outputs):
      pair.warp[rows] = pair.bound[rows]


class _CSensorContext:
  """mjlab's sensor context, except that depth frames come from ray casting and
  Warp renders RGB and segmentation frames only when they are read."""

  def __init__(
    self,
    warp_context,
    depth: RaycastDepthRenderer | None,
    render_warp_frames: Callable[[], None],
  ) -> None:
    self._warp_context = warp_context
    self._depth = depth
    self._render_warp_frames = render_warp_frames

  def get_depth(self, cam_idx: int) -> torch.Tensor:
    assert self._depth is not None, "no depth camera on this scene"
    return self._depth.depth[cam_idx]

  def get_rgb(self, cam_idx: int) -> torch.Tensor:
    self._render_warp_frames()
    return self._warp_context.get_rgb(cam_idx)

  def get_segmentation(self, cam_idx: int) -> torch.Tensor:
    self._render_warp_frames()
    return self._warp_context.get_segmentation(cam_idx)

  def __getattr__(self, name: str):
    return getattr(self._warp_context, name)


def cap_torch_threads() -> None:
  """One torch thread while MuJoCo C owns the cores: torch's idle OpenMP workers
  spin and would take cycles from mjbatch's pool, which does the heavy work."""
  torch.set_num_threads(1)


def on_all_cores(work: Callable[_P, _R]) -> Callable[_P, _R]:
  """``work`` with torch on every core, then back to the one thread the physics
  leaves it (:func:`cap_torch_threads`): for network updates, which run while
  the physics waits."""

  @functools.wraps(work)
  def on_every_core(*args: _P.args, **kwargs: _P.kwargs) -> _R:
    torch.set_num_threads(physics_threads())
    try:
      return work(*args, **kwargs)
    finally:
      torch.set_num_threads(1)

  return on_every_core
