"""Events: the ball attacker's chase."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from dribblelab.spec import ATTACKER_MODE
from dribblelab.tasks.dribble.mdp import geometry
from dribblelab.tasks.dribble.mdp.commands import write_obstacle_pose

if TYPE_CHECKING:
  from mjlab.envs.manager_based_rl_env import ManagerBasedRlEnv

__all__ = ["ATTACKER_MODE", "chase_ball"]


def chase_ball(env: ManagerBasedRlEnv, env_ids: torch.Tensor | None) -> None:
  """Move every ball attacker straight toward the ball at its episode's speed.

  Runs once per policy step (mode "step"), before mjlab's forward pass, so the new
  mocap pose is what the next physics steps and this step's observations see. The
  attacker keeps pushing once it reaches the ball: it is meant to steal it.
  """
  del env_ids  # Step events act on every env.
  term = geometry.target_term(env)
  attacking = term.obstacle_mode == ATTACKER_MODE
  to_ball = geometry.ball(env).data.root_link_pos_w[:, :2] - term.obstacle_xy_w
  direction = to_ball / torch.norm(to_ball, dim=-1, keepdim=True).clamp(min=1e-6)
  velocity = direction * (term.attacker_speed * attacking.float())[:, None]
  term.obstacle_vel_w = velocity
  term.obstacle_xy_w = term.obstacle_xy_w + velocity * env.step_dt
  all_envs = torch.arange(env.num_envs, device=env.device)
  write_obstacle_pose(term.obstacle, term.obstacle_xy_w, all_envs)
