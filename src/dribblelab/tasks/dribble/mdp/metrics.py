"""Per-step signals that evaluation needs, as mjlab metrics terms.

The evaluation protocol calls these same functions each step; during training the
metrics manager logs their episode averages.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from dribblelab.scene.ball import BALL_RADIUS
from dribblelab.scene.obstacle import OBSTACLE_RADIUS
from dribblelab.spec import is_blocked
from dribblelab.tasks.dribble.mdp import geometry
from dribblelab.tasks.dribble.mdp.rewards import contact_indicator

if TYPE_CHECKING:
  from mjlab.envs.manager_based_rl_env import ManagerBasedRlEnv

IN_VIEW_MAX_DEPTH = 6.0
"""Beyond this depth the camera's image is clipped, so the ball is not "seen"."""


def robot_obstacle_contact(env: ManagerBasedRlEnv) -> torch.Tensor:
  return contact_indicator(env, "robot_obstacle_contact")


def ball_obstacle_contact(env: ManagerBasedRlEnv) -> torch.Tensor:
  return contact_indicator(env, "ball_obstacle_contact")


def ball_obstacle_clearance(env: ManagerBasedRlEnv) -> torch.Tensor:
  """Surface-to-surface planar gap between ball and obstacle, m (inf if absent)."""
  term = geometry.target_term(env)
  centre = torch.norm(
    geometry.ball(env).data.root_link_pos_w[:, :2] - term.obstacle_xy_w, dim=-1
  )
  gap = centre - BALL_RADIUS - OBSTACLE_RADIUS
  return torch.where(term.obstacle_present, gap, torch.full_like(gap, float("inf")))


def blocked(env: ManagerBasedRlEnv) -> torch.Tensor:
  """1 when the obstacle blocks the ball's way (the paper's definition)."""
  term = geometry.target_term(env)
  ball_xy = geometry.ball(env).data.root_link_pos_w[:, :2]
  return is_blocked(
    ball_xy, term.target_w, term.obstacle_xy_w, term.obstacle_present
  ).float()


def ball_in_view(env: ManagerBasedRlEnv) -> torch.Tensor:
  return geometry.ball_in_view(env, IN_VIEW_MAX_DEPTH).float()


def finite_clearance(env: ManagerBasedRlEnv) -> torch.Tensor:
  """Clearance for logging: absent obstacles count as 10 m, not infinity."""
  return ball_obstacle_clearance(env).clamp(max=10.0)


def velocity_tracking_error(env: ManagerBasedRlEnv, command_name: str) -> torch.Tensor:
  """Planar error |v_cmd - v_base| in m/s, heading frame (the walking stage)."""
  command = env.command_manager.get_command(command_name)[:, :2]
  velocity = geometry.robot(env).data.root_link_lin_vel_b[:, :2]
  return torch.norm(command - velocity, dim=-1)


def commanded_speed(env: ManagerBasedRlEnv, command_name: str) -> torch.Tensor:
  """|v_cmd| in m/s (to read tracking errors against the speeds asked for)."""
  return torch.norm(env.command_manager.get_command(command_name)[:, :2], dim=-1)


def robot_ball_distance(env: ManagerBasedRlEnv) -> torch.Tensor:
  """Planar robot-ball distance, m: averaged over an episode, how near the robot
  keeps to the ball (stage 0 has to walk up to it first)."""
  return geometry.robot_ball_distance_xy(env)


def ball_progress(env: ManagerBasedRlEnv) -> torch.Tensor:
  """Ball-target distance closed in this step, m, from the ball's velocity (the
  rate at which |target - ball| shrinks, times the step): summed over an episode,
  how far the ball was moved toward the target."""
  ball = geometry.ball(env).data
  to_target = geometry.target_term(env).target_w - ball.root_link_pos_w[:, :2]
  direction = to_target / torch.norm(to_target, dim=-1, keepdim=True).clamp(min=1e-6)
  closing_speed = torch.sum(ball.root_link_lin_vel_w[:, :2] * direction, dim=-1)
  return closing_speed * env.step_dt
