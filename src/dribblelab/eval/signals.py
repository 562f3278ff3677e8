"""What one env step contributes to the trial records, read off the simulator.

:func:`measure` reads the step's contacts, clearances, velocity errors and
positions for every env at once; :func:`outcome_of` names how an ended trial
ended. The per-trial sums live in :mod:`dribblelab.eval.trials`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from dribblelab.eval.records import Outcome
from dribblelab.tasks.dribble.mdp import geometry, metrics

MOVING_BALL_SPEED = 0.05
"""Below this ball speed (m/s) the angular error e_ang is undefined and skipped."""


@dataclass
class StepSignals:
  """Everything one step contributes to the records, [B] or [B, k] on the CPU."""

  robot_contact: torch.Tensor
  ball_contact: torch.Tensor
  clearance: torch.Tensor
  blocked: torch.Tensor
  in_view: torch.Tensor
  e_vec: torch.Tensor
  e_spd: torch.Tensor
  e_ang: torch.Tensor
  ang_defined: torch.Tensor
  truth: torch.Tensor
  """The privileged observation (ball pos, vel, obstacle pos, vel, present)."""
  positions: torch.Tensor
  """[B, 8]: env-local robot xy, ball xy, obstacle xy, target xy."""


def measure(env, truth: torch.Tensor, in_view: torch.Tensor) -> StepSignals:
  """Signals of the step just taken. ``truth`` (the privileged observation) and
  ``in_view`` are those of the frame the policy acted on, so perception errors
  compare an estimate with the state it estimates."""
  term = geometry.target_term(env)
  ball_vel = geometry.ball(env).data.root_link_lin_vel_w[:, :2]
  cmd = term.ball_cmd_w
  speed, speed_cmd = ball_vel.norm(dim=-1), cmd.norm(dim=-1)
  cosine = (ball_vel * cmd).sum(-1) / (speed * speed_cmd).clamp(min=1e-9)
  origin = env.scene.env_origins[:, :2]
  positions = torch.cat(
    [
      geometry.robot(env).data.root_link_pos_w[:, :2] - origin,
      geometry.ball(env).data.root_link_pos_w[:, :2] - origin,
      term.obstacle_xy_w - origin,
      term.target_w - origin,
    ],
    dim=-1,
  )
  signals = StepSignals(
    robot_contact=metrics.robot_obstacle_contact(env) > 0,
    ball_contact=metrics.ball_obstacle_contact(env) > 0,
    clearance=metrics.ball_obstacle_clearance(env),
    blocked=metrics.blocked(env) > 0,
    in_view=in_view,
    e_vec=(ball_vel - cmd).norm(dim=-1),
    e_spd=(speed - speed_cmd).abs(),
    e_ang=torch.rad2deg(torch.acos(cosine.clamp(-1.0, 1.0))),
    ang_defined=(speed >= MOVING_BALL_SPEED) & (speed_cmd > 0),
    truth=truth,
    positions=positions,
  )
  return StepSignals(**{k: v.detach().cpu() for k, v in vars(signals).items()})


OUTCOME_TERMS: tuple[tuple[str, Outcome], ...] = (
  ("success", "success"),
  ("fall", "fall"),
  ("ball_lost", "ball_lost"),
)
"""Termination term -> outcome, in the order they are checked."""


def outcome_of(env, i: int) -> Outcome:
  """The first termination that fired for env i; a timeout otherwise."""
  for name, outcome in OUTCOME_TERMS:
    if bool(env.termination_manager.get_term(name)[i]):
      return outcome
  return "timeout"
