"""A planning layer in front of the actor: the commanded ball velocity bent around
the obstacle the policy believes in.

Not the paper. The paper's actor observes the straight command (ball to target)
and must find the way round by itself; ours barely reads the blocker (issue 25:
the action moves 0.07-0.08 when the blocker moves 0.3 m). A stage-0 dribbler
already follows a command in any direction, so a command that itself bends
around the blocker (:func:`detour_velocity`, the bend the ``guided``
variants' rewards and teacher use) asks the actor only to follow it.

Everything is read from what the policy acts on: the ball and obstacle in the
robot's heading frame (the truth for a phase-1 policy, the visual module's
estimate for the deployable one) and the command's own direction as the target's.
"""

from __future__ import annotations

import torch

from dribblelab.spec import (
  BALL_COMMAND,
  BALL_POS,
  OBSTACLE_POS,
  OBSTACLE_PRESENT,
  is_blocked,
)

DETOUR_TARGET_M = 10.0
"""The target's distance assumed when bending the command from observations alone
(they give its direction, not its distance): beyond any blocker that counts."""


def detour_velocity(
  cmd_w: torch.Tensor,
  ball_xy: torch.Tensor,
  target_xy: torch.Tensor,
  obstacle_xy: torch.Tensor,
  present: torch.Tensor,
  clearance: float,
  near_m: float = 0.0,
) -> torch.Tensor:
  """The commanded ball velocity [B, 2] bent around a blocking obstacle.

  While the obstacle blocks the ball's way (:func:`dribblelab.spec.is_blocked`), the
  velocity keeps its speed but points at a waypoint ``clearance`` metres beside the
  obstacle, across the ball-to-target line, on the side away from the obstacle's own
  offset (the shorter way round). Once the ball is that far to the side the obstacle
  no longer blocks and the velocity points at the target again. With ``near_m`` > 0
  the bend also holds while the ball is within ``near_m`` of the obstacle's centre
  and not yet past it (beside it, or pressed against it: states where the blocked
  predicate already reads false but the way on still runs into the obstacle).
  Other rows are returned unchanged.
  """
  to_target = target_xy - ball_xy
  along = to_target / torch.norm(to_target, dim=-1, keepdim=True).clamp(min=1e-6)
  across = torch.stack([-along[:, 1], along[:, 0]], dim=-1)
  offset = torch.sum((obstacle_xy - ball_xy) * across, dim=-1, keepdim=True)
  # An obstacle dead on the line is passed on the left (+across).
  side = torch.where(offset > 0, -1.0, 1.0)
  waypoint = obstacle_xy + side * clearance * across
  to_waypoint = waypoint - ball_xy
  direction = to_waypoint / torch.norm(to_waypoint, dim=-1, keepdim=True).clamp(
    min=1e-6
  )
  bent = direction * torch.norm(cmd_w, dim=-1, keepdim=True)
  blocked = is_blocked(ball_xy, target_xy, obstacle_xy, present)
  if near_m > 0.0:
    to_obstacle = obstacle_xy - ball_xy
    not_past = torch.sum(to_obstacle * along, dim=-1) > -0.25 * near_m
    near = torch.norm(to_obstacle, dim=-1) < near_m
    blocked = blocked | (near & not_past & present)
  return torch.where(blocked[:, None], bent, cmd_w)


def robot_way_blocked(
  ball_xy: torch.Tensor, obstacle_xy: torch.Tensor, present: torch.Tensor
) -> torch.Tensor:
  """[B] True where the obstacle blocks the robot's own straight way to the ball:
  the paper's blocked predicate with the robot (the origin of these robot-frame
  positions [B, 2]) in the ball's place and the ball in the target's.

  Measured (issue 25, session 22): in the static trials where the robot touched
  the blocker the ball was beside it or past it, and with the ball bent wide the
  robot's straight way to it ran within touching of the blocker in 15 of 16."""
  return is_blocked(torch.zeros_like(ball_xy), ball_xy, obstacle_xy, present)


def robot_way_to_ball(
  ball_xy: torch.Tensor,
  obstacle_xy: torch.Tensor,
  present: torch.Tensor,
  clearance: float,
) -> torch.Tensor:
  """The direction [B, 2] (unit, robot frame) the robot should walk to reach the
  ball: straight at it, or, while the obstacle blocks that way
  (:func:`robot_way_blocked`), at a waypoint ``clearance`` metres beside the
  obstacle on the shorter way round (the bend of :func:`detour_velocity`)."""
  to_ball = ball_xy / torch.norm(ball_xy, dim=-1, keepdim=True).clamp(min=1e-6)
  origin = torch.zeros_like(ball_xy)
  return detour_velocity(to_ball, origin, ball_xy, obstacle_xy, present, clearance)


def bent_proprio(
  proprio: torch.Tensor,
  privileged: torch.Tensor,
  clearance_m: float,
  near_m: float = 0.0,
) -> torch.Tensor:
  """``proprio`` [B, 73] with its commanded ball velocity bent to pass
  ``clearance_m`` beside the obstacle of ``privileged`` [B, 11] (ball and obstacle
  in the heading frame, the privileged layout) while it blocks the ball's way or,
  with ``near_m`` > 0, while the ball is that near it and not past it. Rows with no
  blocking obstacle keep their command. A new tensor; ``proprio`` is unchanged."""
  command = proprio[..., BALL_COMMAND]
  ball = privileged[..., BALL_POS][..., :2]
  speed = torch.norm(command, dim=-1, keepdim=True)
  target = ball + command / speed.clamp(min=1e-6) * DETOUR_TARGET_M * (speed > 0)
  bent = detour_velocity(
    command,
    ball,
    target,
    privileged[..., OBSTACLE_POS],
    privileged[..., OBSTACLE_PRESENT].squeeze(-1) > 0.5,
    clearance_m,
    near_m,
  )
  return torch.cat(
    [proprio[..., : BALL_COMMAND.start], bent, proprio[..., BALL_COMMAND.stop :]],
    dim=-1,
  )
