"""Hand-built scenes for tests."""

from __future__ import annotations

import torch

from dribblelab.scene import OBSTACLE_PARK_XY
from dribblelab.tasks.dribble.mdp.scene_sampler import SceneBatch


def scene(
  robot_xy=(0.0, 0.0),
  robot_yaw=0.0,
  ball_xy=(0.5, 0.0),
  target_xy=(4.0, 0.0),
  obstacle_xy=OBSTACLE_PARK_XY,
  obstacle_mode=0,
  attacker_speed=0.0,
  ball_speed_command=0.6,
) -> SceneBatch:
  def vec(v):
    return torch.tensor([list(v)], dtype=torch.float32)

  return SceneBatch(
    robot_xy=vec(robot_xy),
    robot_yaw=torch.tensor([robot_yaw]),
    ball_xy=vec(ball_xy),
    target_xy=vec(target_xy),
    obstacle_xy=vec(obstacle_xy),
    obstacle_mode=torch.tensor([obstacle_mode]),
    attacker_speed=torch.tensor([attacker_speed]),
    ball_speed_command=torch.tensor([ball_speed_command]),
  )


def reset_with(env, scenes: list[SceneBatch]) -> dict[str, torch.Tensor]:
  """Reset every env of ``env`` into the given scenes (one per env); returns the
  observations after the reset."""
  term = env.command_manager.get_term("target")
  ids = torch.arange(len(scenes))
  term.set_next_scenes(ids, SceneBatch.cat(scenes))
  obs, _ = env.reset(env_ids=ids)
  return obs
