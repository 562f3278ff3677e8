"""The actor's inputs, built from a :class:`RobotState` as the simulator built them
in training (terms and order from the sidecar's observation layout)."""

from __future__ import annotations

import math

import numpy as np

from dribblelab.robot.sidecar import DepthParams, Sidecar
from dribblelab.robot.state import RobotState


def quat_rotate_inverse(quat_wxyz: np.ndarray, vec: np.ndarray) -> np.ndarray:
  """``vec`` expressed in the frame of the rotation ``quat_wxyz``: R^T v."""
  w, x, y, z = quat_wxyz / np.linalg.norm(quat_wxyz)
  rot = np.array(
    [
      [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
  )
  return rot.T @ vec


def projected_gravity(quat_wxyz: np.ndarray) -> np.ndarray:
  """Gravity's direction [3] in the trunk frame (mjlab's ``projected_gravity``)."""
  return quat_rotate_inverse(quat_wxyz, np.array([0.0, 0.0, -1.0]))


def tilt_rad(quat_wxyz: np.ndarray) -> float:
  """Angle between the trunk's z axis and the vertical."""
  gravity = projected_gravity(quat_wxyz)
  return float(math.acos(np.clip(-gravity[2], -1.0, 1.0)))


def gait_clock(phase: float) -> np.ndarray:
  """[sin(2 pi phase), cos(2 pi phase)], the gait command the actor reads."""
  angle = 2.0 * math.pi * phase
  return np.array([math.sin(angle), math.cos(angle)])


def proprio(
  sidecar: Sidecar,
  state: RobotState,
  last_action: np.ndarray,
  gait_phase: float,
  ball_command_b: np.ndarray,
) -> np.ndarray:
  """The [1, proprio_dim] float32 vector, term by term at the sidecar's offsets."""
  body = sidecar.action_index
  terms = {
    "base_ang_vel": state.gyro,
    "projected_gravity": projected_gravity(state.quat_wxyz),
    "joint_pos": state.q[body] - sidecar.default_pos[body],
    "joint_vel": state.dq[body],
    "actions": last_action,
    "gait_phase": gait_clock(gait_phase),
    "ball_velocity_command": ball_command_b,
  }
  out = np.zeros(sidecar.proprio_dim, dtype=np.float32)
  for name, where in sidecar.layout.items():
    out[where] = terms[name]
  return out[None]


def preprocess_depth(depth_m: np.ndarray, params: DepthParams) -> np.ndarray:
  """[1, 1, H, W] float32: invalid (<= 0, NaN) to far, clipped to [near, far],
  divided by far (the sidecar's preprocessing)."""
  if depth_m.shape != (params.height, params.width):
    raise ValueError(
      f"depth image {depth_m.shape}, the policy needs {(params.height, params.width)}: "
      "set the camera's resolution (or resize) to match the sidecar."
    )
  depth = np.nan_to_num(depth_m.astype(np.float32), nan=0.0)
  depth = np.where(depth <= 0.0, params.far_m, depth)
  return (np.clip(depth, params.near_m, params.far_m) / params.far_m)[None, None]
