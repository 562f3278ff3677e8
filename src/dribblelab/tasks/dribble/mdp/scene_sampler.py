"""Draws episode scenes: robot pose, ball, target, obstacle placement and speed.

Pure torch, no environment: training draws from torch's global generator (seeded
with the env), evaluation from a generator seeded by (condition, seed, trial) alone, so every policy meets
exactly the same scenes. All positions are env-local (relative to the env origin).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, fields

import torch

from dribblelab.scene.obstacle import OBSTACLE_PARK_XY
from dribblelab.tasks.dribble.stages import OBSTACLE_MODE_IDS, SceneParams


@dataclass
class SceneBatch:
  """One scene per row. Shapes: [N] or [N, 2]."""

  robot_xy: torch.Tensor
  robot_yaw: torch.Tensor
  ball_xy: torch.Tensor
  target_xy: torch.Tensor
  obstacle_xy: torch.Tensor
  obstacle_mode: torch.Tensor
  """0 absent, 1 static blocker, 2 ball attacker (see OBSTACLE_MODE_IDS)."""
  attacker_speed: torch.Tensor
  ball_speed_command: torch.Tensor

  def to(self, device: str | torch.device) -> SceneBatch:
    return SceneBatch(
      **{f.name: getattr(self, f.name).to(device) for f in fields(self)}
    )

  def select(self, index: torch.Tensor | slice) -> SceneBatch:
    return SceneBatch(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

  @staticmethod
  def cat(batches: list[SceneBatch]) -> SceneBatch:
    return SceneBatch(
      **{
        f.name: torch.cat([getattr(b, f.name) for b in batches])
        for f in fields(SceneBatch)
      }
    )


def _uniform(
  bounds: tuple[float, float], n: int, generator: torch.Generator | None
) -> torch.Tensor:
  low, high = bounds
  return low + (high - low) * torch.rand(n, generator=generator)


def _unit(angle: torch.Tensor) -> torch.Tensor:
  return torch.stack([torch.cos(angle), torch.sin(angle)], dim=-1)


def sample_scenes(
  params: SceneParams, n: int, generator: torch.Generator | None = None
) -> SceneBatch:
  """Draw n scenes on the CPU (move them with :meth:`SceneBatch.to`)."""
  robot_yaw = _uniform((-math.pi, math.pi), n, generator)
  robot_xy = torch.zeros(n, 2)
  ball_bearing = robot_yaw + _uniform(params.ball_bearing, n, generator)
  ball_xy = robot_xy + _uniform(params.ball_distance, n, generator)[:, None] * _unit(
    ball_bearing
  )
  target_heading = ball_bearing + _uniform(params.target_bearing, n, generator)
  target_dir = _unit(target_heading)
  target_xy = (
    ball_xy + _uniform(params.target_distance, n, generator)[:, None] * target_dir
  )
  normal = torch.stack([-target_dir[:, 1], target_dir[:, 0]], dim=-1)
  segment = target_xy - ball_xy

  # Every draw happens whatever the mode, so the layout of the random stream (and
  # with it robot, ball and target) does not depend on the obstacle mode.
  blocker_xy = (
    ball_xy
    + _uniform(params.blocker_fraction, n, generator)[:, None] * segment
    + _uniform(params.blocker_lateral, n, generator)[:, None] * normal
  )
  side = torch.where(torch.rand(n, generator=generator) < 0.5, -1.0, 1.0)
  attacker_xy = (
    ball_xy
    + _uniform(params.attacker_fraction, n, generator)[:, None] * segment
    + (side * _uniform(params.attacker_lateral, n, generator))[:, None] * normal
  )
  attacker_speed = _uniform(params.attacker_speed, n, generator)
  ball_speed_command = _uniform(params.ball_speed_command, n, generator)
  mode = _obstacle_modes(params, n, generator)  # [N]
  parked = torch.tensor(OBSTACLE_PARK_XY).expand(n, 2)
  candidates = torch.stack([parked, blocker_xy, attacker_xy])  # [3, N, 2]
  return SceneBatch(
    robot_xy=robot_xy,
    robot_yaw=robot_yaw,
    ball_xy=ball_xy,
    target_xy=target_xy,
    obstacle_xy=candidates[mode, torch.arange(n)],
    obstacle_mode=mode,
    attacker_speed=torch.where(mode == 2, attacker_speed, torch.zeros(n)),
    ball_speed_command=ball_speed_command,
  )


def _obstacle_modes(
  params: SceneParams, n: int, generator: torch.Generator | None
) -> torch.Tensor:
  """[N] obstacle mode ids: the row's one mode, or per-episode draws from its mix.

  Called after every other draw: only a mixed row takes anything more from the
  generator, so single-mode rows (every evaluation condition) keep their scenes.
  """
  if params.obstacle_mix is None:
    return torch.full((n,), OBSTACLE_MODE_IDS[params.obstacle_mode], dtype=torch.long)
  cumulative = torch.tensor(params.obstacle_mix).cumsum(0)[:-1]  # [2]
  return torch.bucketize(torch.rand(n, generator=generator), cumulative, right=True)


def trial_seed(condition: str, seed: int, trial: int) -> int:
  """A 63-bit seed that depends on (condition, seed, trial) alone."""
  digest = hashlib.sha256(f"{condition}/{seed}/{trial}".encode()).digest()
  return int.from_bytes(digest[:8], "little") & ((1 << 63) - 1)


def trial_scene(
  params: SceneParams, condition: str, seed: int, trial: int
) -> SceneBatch:
  """The one scene of evaluation trial (condition, seed, trial)."""
  generator = torch.Generator().manual_seed(trial_seed(condition, seed, trial))
  return sample_scenes(params, 1, generator)
