"""Shared geometry of the dribbling scene: frames, the head camera's projection.

Every observation, reward, metric and evaluation signal reads the scene through
these few functions, so a frame convention lives in one place.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from mjlab.entity import Entity
from mjlab.utils.lab_api.math import quat_apply_inverse, yaw_quat

from dribblelab.policy.command_bend import detour_velocity
from dribblelab.robots import t1

if TYPE_CHECKING:
  from mjlab.envs.manager_based_rl_env import ManagerBasedRlEnv

  from dribblelab.tasks.dribble.mdp.commands import TargetCommand

CAMERA_MODEL_NAME = f"robot/{t1.HEAD_CAMERA}"


def target_term(env: ManagerBasedRlEnv) -> TargetCommand:
  return env.command_manager.get_term("target")  # type: ignore[return-value]


def robot(env: ManagerBasedRlEnv) -> Entity:
  return env.scene["robot"]


def ball(env: ManagerBasedRlEnv) -> Entity:
  return env.scene["ball"]


def to_yaw_frame(env: ManagerBasedRlEnv, vec_w_xy: torch.Tensor) -> torch.Tensor:
  """Planar world vectors [B, 2] into the robot's heading frame [B, 2]."""
  vec3 = torch.cat([vec_w_xy, torch.zeros_like(vec_w_xy[:, :1])], dim=-1)
  return quat_apply_inverse(yaw_quat(robot(env).data.root_link_quat_w), vec3)[:, :2]


def ball_pos_b(env: ManagerBasedRlEnv) -> torch.Tensor:
  """Ball centre relative to the trunk, in the trunk frame [B, 3]."""
  data = robot(env).data
  rel = ball(env).data.root_link_pos_w - data.root_link_pos_w
  return quat_apply_inverse(data.root_link_quat_w, rel)


def ball_vel_b(env: ManagerBasedRlEnv) -> torch.Tensor:
  """Ball linear velocity (world) expressed in the trunk frame [B, 3]."""
  return quat_apply_inverse(
    robot(env).data.root_link_quat_w, ball(env).data.root_link_lin_vel_w
  )


def obstacle_pos_yaw(env: ManagerBasedRlEnv) -> torch.Tensor:
  """Obstacle relative to the trunk in the heading frame [B, 2]; 0 when absent."""
  term = target_term(env)
  rel = term.obstacle_xy_w - robot(env).data.root_link_pos_w[:, :2]
  return to_yaw_frame(env, rel) * term.obstacle_present[:, None]


def obstacle_vel_yaw(env: ManagerBasedRlEnv) -> torch.Tensor:
  """Obstacle velocity in the heading frame [B, 2]; 0 when absent."""
  term = target_term(env)
  return to_yaw_frame(env, term.obstacle_vel_w) * term.obstacle_present[:, None]


def robot_ball_distance_xy(env: ManagerBasedRlEnv) -> torch.Tensor:
  delta = ball(env).data.root_link_pos_w[:, :2] - robot(env).data.root_link_pos_w[:, :2]
  return torch.norm(delta, dim=-1)


def ball_target_distance(env: ManagerBasedRlEnv) -> torch.Tensor:
  return torch.norm(
    ball(env).data.root_link_pos_w[:, :2] - target_term(env).target_w, dim=-1
  )


def camera_id(env: ManagerBasedRlEnv) -> int:
  return env.sim.mj_model.camera(CAMERA_MODEL_NAME).id


def project_to_head_camera(
  env: ManagerBasedRlEnv, points_w: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
  """Pinhole projection of world points [B, 3] into the head camera.

  Returns (column, row, depth), each [B]: pixel coordinates with row 0 at the top of
  the image, and planar depth along the optical axis (what MuJoCo renders).
  """
  cam = camera_id(env)
  cam_pos = env.sim.data.cam_xpos[:, cam]  # [B, 3]
  cam_mat = env.sim.data.cam_xmat[:, cam].reshape(-1, 3, 3)  # columns: cam axes
  v = torch.einsum("bji,bj->bi", cam_mat, points_w - cam_pos)  # R^T (p - c)
  depth = -v[:, 2]  # MuJoCo cameras look along their -z.
  focal = t1.depth_focal_px()
  safe = depth.clamp(min=1e-6)
  column = t1.DEPTH_WIDTH / 2 + focal * v[:, 0] / safe
  row = t1.DEPTH_HEIGHT / 2 - focal * v[:, 1] / safe
  return column, row, depth


def ball_in_view(env: ManagerBasedRlEnv, max_depth: float) -> torch.Tensor:
  """[B] bool: the ball's centre projects inside the depth image, in range."""
  column, row, depth = project_to_head_camera(env, ball(env).data.root_link_pos_w)
  return (
    (depth > 0.05)
    & (depth < max_depth)
    & (column >= 0)
    & (column < t1.DEPTH_WIDTH)
    & (row >= 0)
    & (row < t1.DEPTH_HEIGHT)
  )


def reward_ball_cmd_w(
  env: ManagerBasedRlEnv, detour_clearance: float, detour_near: float = 0.0
) -> torch.Tensor:
  """The ball velocity [B, 2] the tracking rewards pay for: the command itself, or,
  with ``detour_clearance`` > 0, the command bent around a blocking obstacle
  (:func:`detour_velocity`). The actor observes the straight command, unless it
  bends it itself (the ``bent`` variant, :mod:`policy.command_bend`)."""
  term = target_term(env)
  if detour_clearance <= 0.0:
    return term.ball_cmd_w
  return detour_velocity(
    term.ball_cmd_w,
    ball(env).data.root_link_pos_w[:, :2],
    term.target_w,
    term.obstacle_xy_w,
    term.obstacle_present,
    detour_clearance,
    detour_near,
  )
