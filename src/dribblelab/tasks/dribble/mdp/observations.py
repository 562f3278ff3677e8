"""Observation terms that mjlab does not already provide."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from mjlab.sensor import CameraSensor

from dribblelab.tasks.dribble.mdp import geometry

if TYPE_CHECKING:
  from mjlab.envs.manager_based_rl_env import ManagerBasedRlEnv


def ball_pos_b(env: ManagerBasedRlEnv) -> torch.Tensor:
  """Ball position in the trunk frame [B, 3]."""
  return geometry.ball_pos_b(env)


def ball_vel_b(env: ManagerBasedRlEnv) -> torch.Tensor:
  """Ball velocity in the trunk frame [B, 3]."""
  return geometry.ball_vel_b(env)


def obstacle_pos_b(env: ManagerBasedRlEnv) -> torch.Tensor:
  """Nearest (the only) obstacle in the heading frame [B, 2], zero when absent."""
  return geometry.obstacle_pos_yaw(env)


def obstacle_vel_b(env: ManagerBasedRlEnv) -> torch.Tensor:
  """Obstacle velocity in the heading frame [B, 2], zero when absent."""
  return geometry.obstacle_vel_yaw(env)


def obstacle_present(env: ManagerBasedRlEnv) -> torch.Tensor:
  """1 when an obstacle is active in this episode [B, 1]."""
  return geometry.target_term(env).obstacle_present.float()[:, None]


PRIVILEGED_FUNCS = {
  "ball_pos": ball_pos_b,
  "ball_vel": ball_vel_b,
  "obstacle_pos": obstacle_pos_b,
  "obstacle_vel": obstacle_vel_b,
  "obstacle_present": obstacle_present,
}
"""The privileged group's terms in the order of ``spec.PRIVILEGED_LAYOUT``: the
task's group and the robust fine-tune's perturbed copy of it both read this."""


def ball_in_view(env: ManagerBasedRlEnv, max_depth: float) -> torch.Tensor:
  """1 where the ball's centre projects into the head camera's image [B, 1]."""
  return geometry.ball_in_view(env, max_depth).float()[:, None]


def command_xy(env: ManagerBasedRlEnv, command_name: str) -> torch.Tensor:
  """The planar part [B, 2] of a command term's command (the walk's base velocity)."""
  return env.command_manager.get_command(command_name)[:, :2]


def absent(env: ManagerBasedRlEnv, dim: int) -> torch.Tensor:
  """Zeros [B, dim]: an input of the shared layout that a task does not have."""
  return torch.zeros(env.num_envs, dim, device=env.device)


def target_pos_b(env: ManagerBasedRlEnv) -> torch.Tensor:
  """Target relative to the trunk in the heading frame [B, 2] (critic only)."""
  rel = (
    geometry.target_term(env).target_w - geometry.robot(env).data.root_link_pos_w[:, :2]
  )
  return geometry.to_yaw_frame(env, rel)


def depth_image(
  env: ManagerBasedRlEnv, sensor_name: str, near: float, far: float
) -> torch.Tensor:
  """Planar depth [B, 1, H, W], clipped to [near, far] and divided by far.

  MuJoCo Warp reads 0.0 where a ray hits nothing; those pixels become the far value
  (1.0), so "nothing there" and "far away" look alike, as on a real depth camera.
  """
  sensor: CameraSensor = env.scene[sensor_name]
  depth = sensor.data.depth
  assert depth is not None, f"Camera '{sensor_name}' renders no depth."
  depth = depth.permute(0, 3, 1, 2)  # [B, 1, H, W]
  # One new tensor, changed in place: the same values as clamping a copy with the
  # misses set to far (far lies in [near, far]), at a quarter of the allocations.
  image = depth.clamp(min=near, max=far)
  image.masked_fill_(depth <= 0.0, far)
  return image.div_(far)
