"""The privileged observation with errors of the visual module's kind and size.

The robust fine-tune of stage 3 (``dribble train --stage robust``) trains the actor
on this in place of the truth, so that it keeps dribbling on the phase-2 module's
estimate. mjlab's noise models add independent noise per component; the module's
mistakes are not of that kind: it sees a phantom obstacle for long stretches of an
obstacle-free episode, and when it reports no obstacle it reports zeros for all of
the obstacle's entries, as the truth does (``visual.privileged_estimate``). So the
whole 11-value group is perturbed by one term, with per-episode state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from dribblelab.spec import (
  BALL_POS,
  BALL_VEL,
  OBSTACLE_POS,
  OBSTACLE_PRESENT,
  OBSTACLE_VEL,
)
from dribblelab.tasks.dribble.mdp import observations

if TYPE_CHECKING:
  from mjlab.envs.manager_based_rl_env import ManagerBasedRlEnv
  from mjlab.managers.observation_manager import ObservationTermCfg


@dataclass(frozen=True)
class PrivilegedErrors:
  """Error sizes, per component (m, m/s). The defaults are chosen so that the mean
  error norms match the shipped module's on the full protocol (docs/results.md,
  Table 3): ball position 0.04-0.13 m, ball velocity 0.13-0.16 m/s, obstacle
  position 0.68-0.79 m, obstacle velocity 0.07-0.16 m/s; with no obstacle it
  reported one on about half of the steps."""

  ball_pos_bias: float = 0.03
  """Std of a per-episode offset of the ball position."""
  ball_pos_step: float = 0.02
  """Std of fresh noise on the ball position at every step."""
  ball_vel_bias: float = 0.04
  ball_vel_step: float = 0.07
  obstacle_pos_bias: float = 0.5
  obstacle_pos_step: float = 0.2
  obstacle_vel_step: float = 0.08
  phantom_share: float = 0.5
  """Share of obstacle-free episodes in which a phantom obstacle is reported."""
  phantom_distance: tuple[float, float] = (1.0, 3.0)
  """Range of the phantom's distance from the robot; its bearing is uniform, it
  stays put in the robot's heading frame for the episode and its velocity reads 0."""
  miss_share: float = 0.05
  """Share of episodes with an obstacle in which it is reported absent."""

  def __post_init__(self) -> None:
    for name in ("phantom_share", "miss_share"):
      if not 0.0 <= getattr(self, name) <= 1.0:
        raise ValueError(f"{name} must lie in [0, 1], got {getattr(self, name)}.")
    low, high = self.phantom_distance
    if not 0.0 < low <= high:
      raise ValueError(
        f"phantom_distance {self.phantom_distance} must be 0 < low <= high."
      )


def true_privileged(env: ManagerBasedRlEnv) -> torch.Tensor:
  """The privileged observation [B, 11] in its layout (the task's five terms)."""
  funcs = observations.PRIVILEGED_FUNCS.values()
  return torch.cat([func(env) for func in funcs], dim=-1)


class perturbed_privileged:
  """Observation term: the privileged group with the module's kind of errors.

  params: ``errors`` (a :class:`PrivilegedErrors`). Per episode it draws the
  offsets, whether a phantom is reported (obstacle-free episodes) or the obstacle
  missed (the others), and where the phantom stands."""

  def __init__(self, cfg: ObservationTermCfg, env: ManagerBasedRlEnv) -> None:
    self.errors: PrivilegedErrors = cfg.params["errors"]
    n, device = env.num_envs, env.device
    self.ball_pos_bias = torch.zeros(n, 3, device=device)
    self.ball_vel_bias = torch.zeros(n, 3, device=device)
    self.obstacle_pos_bias = torch.zeros(n, 2, device=device)
    self.phantom_pos = torch.zeros(n, 2, device=device)
    self.flip_draw = torch.ones(n, device=device)
    """Uniform draw per episode; the presence is wrong where it falls below the
    share that applies (phantom or miss), read at each step because the episode's
    obstacle mode is drawn by the command at the same reset."""
    self.reset(None)

  def reset(self, env_ids: torch.Tensor | slice | None = None) -> None:
    ids = slice(None) if env_ids is None else env_ids
    e = self.errors
    count = self.flip_draw[ids].shape[0]
    device = self.flip_draw.device
    self.ball_pos_bias[ids] = e.ball_pos_bias * torch.randn(count, 3, device=device)
    self.ball_vel_bias[ids] = e.ball_vel_bias * torch.randn(count, 3, device=device)
    self.obstacle_pos_bias[ids] = e.obstacle_pos_bias * torch.randn(
      count, 2, device=device
    )
    low, high = e.phantom_distance
    distance = low + (high - low) * torch.rand(count, device=device)
    bearing = (2.0 * torch.rand(count, device=device) - 1.0) * math.pi
    self.phantom_pos[ids] = torch.stack(
      [distance * torch.cos(bearing), distance * torch.sin(bearing)], dim=-1
    )
    self.flip_draw[ids] = torch.rand(count, device=device)

  def __call__(self, env: ManagerBasedRlEnv, errors: PrivilegedErrors) -> torch.Tensor:
    del errors  # read once in __init__
    return self.perturb(true_privileged(env))

  def perturb(self, truth: torch.Tensor) -> torch.Tensor:
    """``truth`` [B, 11] with this episode's errors."""
    e = self.errors
    out = truth.clone()
    out[:, BALL_POS] += self.ball_pos_bias + e.ball_pos_step * torch.randn_like(
      out[:, BALL_POS]
    )
    out[:, BALL_VEL] += self.ball_vel_bias + e.ball_vel_step * torch.randn_like(
      out[:, BALL_VEL]
    )
    present = truth[:, OBSTACLE_PRESENT].squeeze(-1) > 0.5  # [B]
    seen_pos = (
      truth[:, OBSTACLE_POS]
      + self.obstacle_pos_bias
      + e.obstacle_pos_step * torch.randn_like(out[:, OBSTACLE_POS])
    )
    seen_vel = truth[:, OBSTACLE_VEL] + e.obstacle_vel_step * torch.randn_like(
      out[:, OBSTACLE_VEL]
    )
    phantom = ~present & (self.flip_draw < e.phantom_share)
    missed = present & (self.flip_draw < e.miss_share)
    reported = (present & ~missed) | phantom  # [B]
    pos = torch.where(phantom[:, None], self.phantom_pos, seen_pos)
    vel = torch.where(phantom[:, None], torch.zeros_like(seen_vel), seen_vel)
    shown = reported[:, None].float()
    # An obstacle reported absent reads 0 in every entry, as the truth and the
    # module's estimate do.
    out[:, OBSTACLE_POS] = pos * shown
    out[:, OBSTACLE_VEL] = vel * shown
    out[:, OBSTACLE_PRESENT] = shown
    return out
