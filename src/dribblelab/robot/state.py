"""What a transport delivers each control period, and what the runtime sends back."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RobotState:
  """One reading of the robot, every array in the sidecar's joint (hardware) order."""

  stamp_s: float
  """When it was read, on the runtime's monotonic clock."""
  q: np.ndarray  # [23] rad
  dq: np.ndarray  # [23] rad/s
  gyro: np.ndarray  # [3] rad/s, IMU frame (the trunk's)
  quat_wxyz: np.ndarray  # [4] trunk orientation in the odometry frame
  odom_xy_yaw: np.ndarray  # [3] trunk pose in the start frame: x, y (m), yaw (rad)
  depth_m: np.ndarray | None  # [H, W] planar depth in m, 0 where invalid


@dataclass
class JointCommand:
  """PD targets for every motor: tau = kp (q - q_meas) + kd (dq - dq_meas) + tau."""

  q: np.ndarray  # [23]
  dq: np.ndarray  # [23]
  kp: np.ndarray  # [23]
  kd: np.ndarray  # [23]
  tau: np.ndarray  # [23]

  @staticmethod
  def damping(kd: np.ndarray) -> JointCommand:
    """No position stiffness, only damping: the safe state a fault ends in."""
    zeros = np.zeros_like(kd)
    return JointCommand(q=zeros, dq=zeros, kp=zeros, kd=kd, tau=zeros)
