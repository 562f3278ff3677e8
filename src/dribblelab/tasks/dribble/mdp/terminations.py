"""Episode ends of the paper: success, fall and ball lost (timeout is mjlab's); and
an avoidance variant's: touching a static blocker (``halt``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from dribblelab.spec import STATIC_MODE
from dribblelab.tasks.dribble.mdp import geometry, rewards
from dribblelab.tasks.dribble.stages import SUCCESS_RADIUS

if TYPE_CHECKING:
  from mjlab.envs.manager_based_rl_env import ManagerBasedRlEnv


def ball_at_target(
  env: ManagerBasedRlEnv, radius: float = SUCCESS_RADIUS
) -> torch.Tensor:
  """Success: the ball is within ``radius`` of the target."""
  return geometry.ball_target_distance(env) <= radius


def robot_fell(
  env: ManagerBasedRlEnv, min_height: float, max_tilt: float
) -> torch.Tensor:
  """Fall: the trunk drops below ``min_height`` or tilts beyond ``max_tilt`` rad."""
  data = geometry.robot(env).data
  tilt = torch.acos((-data.projected_gravity_b[:, 2]).clamp(-1.0, 1.0))
  return (data.root_link_pos_w[:, 2] < min_height) | (tilt > max_tilt)


def ball_lost(env: ManagerBasedRlEnv, max_distance: float) -> torch.Tensor:
  """Ball lost: the planar robot-ball distance exceeds ``max_distance``."""
  return geometry.robot_ball_distance_xy(env) > max_distance


def robot_touched_blocker(env: ManagerBasedRlEnv, sensor_name: str) -> torch.Tensor:
  """The robot touches a static blocker (contact sensor ``sensor_name``, robot
  against obstacle). Not the paper's: the ``halt`` variant's, which makes a touch
  cost the rest of the episode's return. An attacker that runs into the robot ends
  nothing: the robot cannot always keep clear of it."""
  touching = rewards.contact_indicator(env, sensor_name) > 0
  return touching & (geometry.target_term(env).obstacle_mode == STATIC_MODE)
