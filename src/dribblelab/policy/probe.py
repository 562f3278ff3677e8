"""How much the phase-1 actor's action responds to its privileged inputs.

Issue 25's measure of whether a policy sees the obstacle: on states where an
obstacle is near the robot, the norm of the change in the 21-d action mean when
the obstacle's privileged position moves 0.3 m (or the obstacle is set absent, or
the ball moves 0.3 m). Measured there: 0.08 after stage 1, 0.007 after stage 2 of
the reference recipe, about 0.5 for the ball, against an action norm of about 4.6.
Pure tensors: training logs the obstacle figure every update, evaluation reads all
three on a rollout (``dribble probe``).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict

from dribblelab.policy.actor import OBSTACLE_TERMS, PRIVILEGED_GROUP, privileged_slice
from dribblelab.spec import BALL_POS, OBSTACLE_POS, OBSTACLE_PRESENT

SHIFT_M = 0.3
"""How far the probe moves the obstacle (or the ball)."""
NEAR_M = 1.2
"""The probe reads only samples whose obstacle is this near the robot."""
MAX_SAMPLES = 4096
"""At most this many near-obstacle samples enter one measurement."""

Edit = Callable[[torch.Tensor, torch.Generator | None], torch.Tensor]
"""Changes a privileged batch [B, 11] in place (the generator draws directions)."""


def obstacle_near(privileged: torch.Tensor, within_m: float) -> torch.Tensor:
  """[...] bool: the privileged observation [..., 11] has an obstacle present
  within ``within_m`` of the robot (planar, its robot-frame position)."""
  present = privileged[..., OBSTACLE_PRESENT].squeeze(-1) > 0.5
  distance = torch.norm(privileged[..., OBSTACLE_POS], dim=-1)
  return present & (distance < within_m)


def _planar_shift(n: int, generator: torch.Generator | None) -> torch.Tensor:
  """[n, 2]: :data:`SHIFT_M` in uniformly random planar directions."""
  angle = 2.0 * torch.pi * torch.rand(n, generator=generator)
  return SHIFT_M * torch.stack([angle.cos(), angle.sin()], dim=-1)


def move_obstacle(privileged: torch.Tensor, generator: torch.Generator | None) -> None:
  shift = _planar_shift(len(privileged), generator).to(privileged.device)
  privileged[:, OBSTACLE_POS] += shift


def remove_obstacle(
  privileged: torch.Tensor, generator: torch.Generator | None
) -> None:
  del generator
  for name in OBSTACLE_TERMS:
    privileged[:, privileged_slice(name)] = 0.0


def move_ball(privileged: torch.Tensor, generator: torch.Generator | None) -> None:
  shift = _planar_shift(len(privileged), generator).to(privileged.device)
  privileged[:, BALL_POS.start : BALL_POS.start + 2] += shift


PROBES: dict[str, Edit] = {
  "obstacle_moved": move_obstacle,
  "obstacle_absent": remove_obstacle,
  "ball_moved": move_ball,
}
"""The edits of issue 25's table, by the name the results use."""


def action_response(
  actor: torch.nn.Module,
  observations: TensorDict,
  edit: Edit = move_obstacle,
  generator: torch.Generator | None = None,
) -> float:
  """Mean norm of the change in ``actor``'s action (its deterministic output) when
  ``edit`` changes the privileged inputs, over the samples [B] of ``observations``
  whose obstacle is within :data:`NEAR_M` of the robot (NaN if none is)."""
  near = torch.nonzero(obstacle_near(observations[PRIVILEGED_GROUP], NEAR_M))
  near = near.squeeze(-1)
  if near.numel() == 0:
    return float("nan")
  keep = torch.randperm(near.numel(), generator=generator)[:MAX_SAMPLES]
  rows = observations[near[keep].to(observations.device)]
  changed = rows.clone()
  edit(changed[PRIVILEGED_GROUP], generator)
  with torch.no_grad():
    change = actor(changed) - actor(rows)
  return float(torch.norm(change, dim=-1).mean())


def obstacle_sensitivity(
  actor: torch.nn.Module,
  observations: TensorDict,
  generator: torch.Generator | None = None,
) -> float:
  """:func:`action_response` to the obstacle moved :data:`SHIFT_M`."""
  return action_response(actor, observations, move_obstacle, generator)
