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
  order = tuple(_get(data, "joints.order", path))
  index = {name: i for i, name in enumerate(order)}
  control = _get(data, "control", path)
  gains = _get(data, "joints.pd_gains", path)
  limits = _get(data, "joints.limits_rad", path)
  default = _get(data, "joints.default_pos_rad", path)
  layout = {}
  for row in _get(data, "observation.layout", path):
    layout[row["term"]] = slice(row["start"], row["start"] + row["size"])
  unknown = set(layout) - set(PROPRIO_TERMS)
  if unknown:
    raise SidecarError(
      f"{path}: observation terms {sorted(unknown)} are unknown to this runtime."
    )
  head = control["head_controller"]
  search = head["search"]
  depth = _get(data, "depth", path)
  return Sidecar(
    joint_order=order,
    default_pos=np.array([default[n] for n in order], dtype=np.float64),
    action_index=np.array([index[n] for n in control["action_joints"]]),
    head_index=np.array([index[n] for n in control["head_joints"]]),
    action_scale=float(control["action_scale_rad"]),
    kp=np.array([gains[n]["kp"] for n in order]),
    kd=np.array([gains[n]["kd"] for n in order]),
    torque_limit=np.array([gains[n]["torque_limit"] for n in order]),
    limits=np.array([limits[n] for n in order], dtype=np.float64),
    rate_hz=float(control["rate_hz"]),
    proprio_dim=int(_get(data, "observation.proprio_dim", path)),
    layout=layout,
    gait_period_s=float(_get(data, "observation.gait_period_s", path)),
    head=HeadLawParams(
      pivot_in_trunk_m=np.array(head["pivot_in_trunk_m"], dtype=np.float64),
      search_amplitude_rad=float(search["amplitude_rad"]),
      search_period_s=float(search["period_s"]),
      search_pitch_rad=float(search["pitch_rad"]),
      rate_limit_rad_s=float(head["rate_limit_rad_s"]),
      reset_yaw_rad=float(head["reset_pose_rad"]["yaw"]),
      reset_pitch_rad=float(head["reset_pose_rad"]["pitch"]),
    ),
    depth=DepthParams(
      height=int(depth["height"]),
      width=int(depth["width"]),
      near_m=float(depth["near_m"]),
      far_m=float(depth["far_m"]),
    ),
    hidden_dim=int(_get(data, "onnx.hidden_dim", path)),
    onnx_inputs=tuple(_get(data, "onnx.inputs", path)),
    onnx_outputs=tuple(_get(data, "onnx.outputs", path)),
    max_tilt_rad=float(_get(data, "safety.max_tilt_rad", path)),
    stale_state_periods=int(_get(data, "safety.stale_state_periods", path)),
    success_radius_m=float(_get(data, "task.success_radius_m", path)),
    ball_speed_range_mps=tuple(_get(data, "task.ball_speed_command_mps", path)),
  )
