"""The commanded ball velocity, from what a robot knows: the target in its start
frame, its odometry and the visual module's own ball estimate.

In training and in `dribble eval` the simulator computes this command from the
true ball and robot pose; here nothing of the simulator enters."""

from __future__ import annotations

import math

import numpy as np

from dribblelab.robot.observation import quat_rotate_inverse

INITIAL_BALL_AHEAD_M = 0.45
"""Where the ball is assumed before the module's first estimate (one control step):
ahead of the feet, as the protocol's scenes place it (0.35-0.6 m)."""


def yaw_of(quat_wxyz: np.ndarray) -> float:
  """The heading (rotation about z) of an orientation."""
  w, x, y, z = quat_wxyz
  return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def to_start_frame(pose_xy_yaw: np.ndarray, origin_xy_yaw: np.ndarray) -> np.ndarray:
  """A planar pose (x, y, yaw) in the frame of the pose ``origin_xy_yaw``."""
  d = _rotate(np.asarray(pose_xy_yaw[:2]) - origin_xy_yaw[:2], -origin_xy_yaw[2])
  return np.array([d[0], d[1], pose_xy_yaw[2] - origin_xy_yaw[2]])


def _rotate(xy: np.ndarray, angle: float) -> np.ndarray:
  c, s = math.cos(angle), math.sin(angle)
  return np.array([c * xy[0] - s * xy[1], s * xy[0] + c * xy[1]])


def trunk_to_heading(quat_wxyz: np.ndarray, vec_b: np.ndarray) -> np.ndarray:
  """A trunk-frame vector [3] in the heading frame (yaw only), planar [2]: the
  trunk's roll and pitch removed, as the simulator's heading frame does."""
  # R v, then undo the yaw: the planar part in the heading frame.
  world = quat_rotate_inverse(
    np.array([quat_wxyz[0], -quat_wxyz[1], -quat_wxyz[2], -quat_wxyz[3]]), vec_b
  )
  return _rotate(world[:2], -yaw_of(quat_wxyz))


class TargetTracker:
  """The ball velocity command toward a target given in the robot's start frame."""

  def __init__(self, target_xy: np.ndarray, speed_mps: float, success_radius_m: float):
    self.target_xy = np.asarray(target_xy, dtype=np.float64)
    self.speed = speed_mps
    self.radius = success_radius_m
    self.ball_xy: np.ndarray | None = None
    """The ball in the start frame, from the module's last estimate."""

  def place(
    self, ball_pos_b: np.ndarray, quat_wxyz: np.ndarray, odom_xy_yaw: np.ndarray
  ) -> np.ndarray:
    """A trunk-frame point seen at pose (``quat_wxyz``, ``odom_xy_yaw``), in the
    start frame [2]."""
    x, y, yaw = odom_xy_yaw
    heading = trunk_to_heading(quat_wxyz, np.asarray(ball_pos_b, dtype=np.float64))
    return np.array([x, y]) + _rotate(heading, yaw)

  def update_ball(
    self, ball_pos_b: np.ndarray, quat_wxyz: np.ndarray, odom_xy_yaw: np.ndarray
  ) -> None:
    """The module's latest ball estimate (trunk frame), seen from that pose."""
    self.ball_xy = self.place(ball_pos_b, quat_wxyz, odom_xy_yaw)

  def command(self, quat_wxyz: np.ndarray, odom_xy_yaw: np.ndarray) -> np.ndarray:
    """[2] the commanded ball velocity in the robot's heading frame, toward the
    target from where the module last placed the ball (before its first estimate,
    :data:`INITIAL_BALL_AHEAD_M` ahead of the robot)."""
    yaw = odom_xy_yaw[2]
    if self.ball_xy is None:
      ahead = np.array([INITIAL_BALL_AHEAD_M, 0.0, 0.0])
      self.ball_xy = self.place(ahead, quat_wxyz, odom_xy_yaw)
    to_target = self.target_xy - self.ball_xy
    distance = float(np.linalg.norm(to_target))
    if distance <= self.radius:
      return np.zeros(2)
    return _rotate(to_target / distance * self.speed, -yaw)
