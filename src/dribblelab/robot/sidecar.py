"""The sidecar JSON of an exported policy, read into arrays the loop uses.

Everything the runtime does that depends on the trained policy comes from here:
the joint order, default pose, action scale and joints, PD gains, joint limits,
the observation layout, the gait clock, the head law and its search sweep, the
depth preprocessing, the recurrent state's size and the safety thresholds.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "dribblelab-policy/1"
PROPRIO_TERMS = (
  "base_ang_vel",
  "projected_gravity",
  "joint_pos",
  "joint_vel",
  "actions",
  "gait_phase",
  "ball_velocity_command",
)
"""The actor's proprioceptive terms this runtime knows how to build."""


class SidecarError(ValueError):
  """A sidecar this runtime cannot run: says what is wrong and what to do."""


@dataclass(frozen=True)
class HeadLawParams:
  pivot_in_trunk_m: np.ndarray  # [3]
  search_amplitude_rad: float
  search_period_s: float
  search_pitch_rad: float
  rate_limit_rad_s: float
  reset_yaw_rad: float
  reset_pitch_rad: float
  low: np.ndarray  # [2] yaw, pitch: the head targets' range
  high: np.ndarray  # [2]
  aim_pitch_offset_rad: float = 0.0
  """How far above the ball estimate the head aims (the policy's own setting)."""


@dataclass(frozen=True)
class DepthParams:
  height: int
  width: int
  near_m: float
  far_m: float


@dataclass(frozen=True)
class Sidecar:
  """One exported deployable policy's contract with the robot."""

  joint_order: tuple[str, ...]
  """Every joint in hardware order (head yaw, head pitch, arms, waist, legs)."""
  default_pos: np.ndarray  # [23]
  action_index: np.ndarray  # [21] positions of the action joints in joint_order
  head_index: np.ndarray  # [2] yaw, pitch
  action_scale: float
  kp: np.ndarray  # [23]
  kd: np.ndarray  # [23]
  torque_limit: np.ndarray  # [23]
  limits: np.ndarray  # [23, 2]
  rate_hz: float
  proprio_dim: int
  layout: dict[str, slice]
  gait_period_s: float
  head: HeadLawParams
  depth: DepthParams
  hidden_dim: int
  onnx_inputs: tuple[str, ...]
  onnx_outputs: tuple[str, ...]
  max_tilt_rad: float
  stale_state_periods: int
  success_radius_m: float
  ball_speed_range_mps: tuple[float, float]

  @property
  def period_s(self) -> float:
    return 1.0 / self.rate_hz


def _get(data: dict[str, Any], path: str, source: Path) -> Any:
  node: Any = data
  for key in path.split("."):
    if not isinstance(node, dict) or key not in node:
      raise SidecarError(
        f"{source}: no '{path}' in the sidecar (an export older than this "
        "runtime?); export the policy again with this version (`dribble export`)."
      )
    node = node[key]
  return node


def load_sidecar(path: Path) -> Sidecar:
  """Read and check ``path``; raises :class:`SidecarError` if it cannot be run."""
  path = Path(path)
  try:
    data = json.loads(path.read_text())
  except (OSError, json.JSONDecodeError) as exc:
    raise SidecarError(f"{path}: not a readable sidecar JSON ({exc}).") from exc
  if data.get("format") != FORMAT:
    raise SidecarError(
      f"{path}: format {data.get('format')!r}, this runtime reads {FORMAT!r}."
    )
  if data.get("policy") != "deployable":
    raise SidecarError(
      f"{path}: a {data.get('policy')} policy; a robot runs the deployable one "
      "(camera and joints only), e.g. models/shipped-deployable.json."
    )

  def g(key: str) -> Any:
    return _get(data, key, path)

  order = tuple(g("joints.order"))
  index = {name: i for i, name in enumerate(order)}
  action_joints, head_joints = g("control.action_joints"), g("control.head_joints")
  for name in (*action_joints, *head_joints):
    if name not in index:
      raise SidecarError(f"{path}: joint '{name}' is not in joints.order.")
  for table in ("joints.pd_gains", "joints.limits_rad", "joints.default_pos_rad"):
    missing = [n for n in order if n not in g(table)]
    if missing:
      raise SidecarError(f"{path}: {table} lacks {missing}; export the policy again.")
  layout = _layout(g("observation.layout"), int(g("observation.proprio_dim")), path)
  head_limits = g("control.head_controller.joint_limits_rad")
  gains, limits = g("joints.pd_gains"), g("joints.limits_rad")
  default = g("joints.default_pos_rad")
  head = "control.head_controller"
  return Sidecar(
    joint_order=order,
    default_pos=np.array([default[n] for n in order], dtype=np.float64),
    action_index=np.array([index[n] for n in action_joints]),
    head_index=np.array([index[n] for n in head_joints]),
    action_scale=float(g("control.action_scale_rad")),
    kp=np.array([gains[n]["kp"] for n in order]),
    kd=np.array([gains[n]["kd"] for n in order]),
    torque_limit=np.array([gains[n]["torque_limit"] for n in order]),
    limits=np.array([limits[n] for n in order], dtype=np.float64),
    rate_hz=float(g("control.rate_hz")),
    proprio_dim=int(g("observation.proprio_dim")),
    layout=layout,
    gait_period_s=float(g("observation.gait_period_s")),
    head=HeadLawParams(
      pivot_in_trunk_m=np.array(g(f"{head}.pivot_in_trunk_m"), dtype=np.float64),
      search_amplitude_rad=float(g(f"{head}.search.amplitude_rad")),
      search_period_s=float(g(f"{head}.search.period_s")),
      search_pitch_rad=float(g(f"{head}.search.pitch_rad")),
      rate_limit_rad_s=float(g(f"{head}.rate_limit_rad_s")),
      reset_yaw_rad=float(g(f"{head}.reset_pose_rad.yaw")),
      reset_pitch_rad=float(g(f"{head}.reset_pose_rad.pitch")),
      low=np.array([head_limits["yaw"][0], head_limits["pitch"][0]]),
      high=np.array([head_limits["yaw"][1], head_limits["pitch"][1]]),
      # Sidecars exported before the setting existed aim at the ball itself.
      aim_pitch_offset_rad=float(g(head).get("aim_pitch_offset_rad", 0.0)),
    ),
    depth=DepthParams(
      height=int(g("depth.height")),
      width=int(g("depth.width")),
      near_m=float(g("depth.near_m")),
      far_m=float(g("depth.far_m")),
    ),
    hidden_dim=int(g("onnx.hidden_dim")),
    onnx_inputs=tuple(g("onnx.inputs")),
    onnx_outputs=tuple(g("onnx.outputs")),
    max_tilt_rad=float(g("safety.max_tilt_rad")),
    stale_state_periods=int(g("safety.stale_state_periods")),
    success_radius_m=float(g("task.success_radius_m")),
    ball_speed_range_mps=tuple(g("task.ball_speed_command_mps")),
  )


def _layout(rows: list, proprio_dim: int, path: Path) -> dict[str, slice]:
  """The observation layout, checked: exactly this runtime's terms, back to back,
  filling ``proprio_dim`` (a term missing would silently read zeros)."""
  layout, offset = {}, 0
  for row in rows:
    if not isinstance(row, dict) or {"term", "start", "size"} - set(row):
      raise SidecarError(f"{path}: a malformed observation.layout row {row!r}.")
    if row["start"] != offset:
      raise SidecarError(f"{path}: observation term '{row['term']}' is not contiguous.")
    layout[row["term"]] = slice(offset, offset + row["size"])
    offset += row["size"]
  if set(layout) != set(PROPRIO_TERMS) or offset != proprio_dim:
    raise SidecarError(
      f"{path}: observation terms {list(layout)} ({offset} values); this runtime "
      f"builds {list(PROPRIO_TERMS)} ({proprio_dim}): export the policy again."
    )
  return layout
