"""One trial's running sums, and what a finished trial leaves behind: its
record in ``trials.jsonl`` and, for a few trials, its trajectory.

Light on purpose (no torch or simulator import): the step signals arrive as
CPU tensors from :func:`dribblelab.eval.signals.measure`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dribblelab.eval.records import (
  Outcome,
  PerceptionSums,
  TrialRecord,
  VelocitySums,
  append_record,
  empty_perception,
  empty_velocity,
)
from dribblelab.spec import BALL_POS, BALL_VEL, OBSTACLE_POS, OBSTACLE_VEL

if TYPE_CHECKING:
  from dribblelab.eval.policies import Estimates
  from dribblelab.eval.signals import StepSignals


@dataclass
class TrialAccumulator:
  """Per-trial sums for one env slot."""

  condition: str
  seed: int
  trial: int
  obstacle_present: bool
  steps: int = 0
  robot_contacts: int = 0
  ball_contacts: int = 0
  robot_touching: bool = False
  ball_touching: bool = False
  min_clearance: float = math.inf
  velocity: dict[str, VelocitySums] = field(default_factory=empty_velocity)
  perception: PerceptionSums = field(default_factory=empty_perception)
  trajectory: list[list[float]] | None = None
  """Env-local positions per step (see :class:`StepSignals`), or None when this
  trial keeps no trajectory."""

  def record(self, outcome: Outcome, step_dt: float) -> TrialRecord:
    time_s = self.steps * step_dt
    return {
      "condition": self.condition,
      "seed": self.seed,
      "trial": self.trial,
      "outcome": outcome,
      "episode_time_s": time_s,
      "time_to_target_s": time_s if outcome == "success" else None,
      "obstacle_present": self.obstacle_present,
      "robot_obstacle_contacts": self.robot_contacts,
      "ball_obstacle_contacts": self.ball_contacts,
      "min_ball_obstacle_clearance_m": self.min_clearance
      if self.obstacle_present
      else None,
      "velocity": self.velocity,
      "perception": self.perception,
    }


def accumulate(
  acc: TrialAccumulator, s: StepSignals, i: int, estimates: Estimates | None
) -> None:
  """Add env ``i``'s share of one step's signals to its trial's sums."""
  acc.steps += 1
  robot_contact, ball_contact = bool(s.robot_contact[i]), bool(s.ball_contact[i])
  # A contact counts once, as it begins.
  acc.robot_contacts += int(robot_contact and not acc.robot_touching)
  acc.ball_contacts += int(ball_contact and not acc.ball_touching)
  acc.robot_touching, acc.ball_touching = robot_contact, ball_contact
  if acc.obstacle_present:
    acc.min_clearance = min(acc.min_clearance, float(s.clearance[i]))
  _add_velocity(acc, s, i)
  _add_perception(acc, s, i, estimates)
  if acc.trajectory is not None:
    acc.trajectory.append(s.positions[i].tolist())


def _add_velocity(acc: TrialAccumulator, s: StepSignals, i: int) -> None:
  segments = ["all"]
  if acc.obstacle_present:
    segments.append("blocked" if bool(s.blocked[i]) else "unblocked")
  for name in segments:
    seg = acc.velocity[name]
    seg["e_vec_sum"] += float(s.e_vec[i])
    seg["e_spd_sum"] += float(s.e_spd[i])
    seg["n"] += 1
    if bool(s.ang_defined[i]):
      seg["e_ang_sum"] += float(s.e_ang[i])
      seg["n_ang"] += 1


def _add_perception(
  acc: TrialAccumulator, s: StepSignals, i: int, estimates: Estimates | None
) -> None:
  p = acc.perception
  p["n_steps"] += 1
  if not bool(s.in_view[i]):
    return
  p["n_in_view"] += 1
  p["n_obs_in_view"] += int(acc.obstacle_present)
  if estimates is None:
    return
  truth = s.truth[i]
  p["n_estimated"] += 1
  p["e_ball_pos_sum"] += float((estimates.ball_pos[i].cpu() - truth[BALL_POS]).norm())
  p["e_ball_vel_sum"] += float((estimates.ball_vel[i].cpu() - truth[BALL_VEL]).norm())
  if acc.obstacle_present:
    p["n_obs_estimated"] += 1
    p["e_obs_pos_sum"] += float(
      (estimates.obstacle_pos[i].cpu() - truth[OBSTACLE_POS]).norm()
    )
    p["e_obs_vel_sum"] += float(
      (estimates.obstacle_vel[i].cpu() - truth[OBSTACLE_VEL]).norm()
    )


def save_trajectory(directory: Path, acc: TrialAccumulator, outcome: Outcome) -> None:
  """``{condition}_s{seed}_t{trial}.npz``: the trial's xy paths and its target."""
  assert acc.trajectory is not None
  arr = np.asarray(acc.trajectory, dtype=np.float32)
  obstacle = arr[:, 4:6] if acc.obstacle_present else np.full_like(arr[:, 4:6], np.nan)
  directory.mkdir(parents=True, exist_ok=True)
  np.savez(
    directory / f"{acc.condition}_s{acc.seed}_t{acc.trial}.npz",
    robot_xy=arr[:, 0:2],
    ball_xy=arr[:, 2:4],
    obstacle_xy=obstacle,
    target_xy=arr[0, 6:8],
    outcome=np.array(outcome),
  )


class RecordWriter:
  """A rollout observer that appends each finished trial's record at once (so an
  interrupted evaluation resumes from it) and saves the trajectories kept."""

  def __init__(self, records_path: Path, trajectory_dir: Path, step_dt: float):
    self.records_path = records_path
    self.trajectory_dir = trajectory_dir
    self.step_dt = step_dt

  def capture(self, env, obs, slots) -> None:
    del env, obs, slots  # records are written once per trial, at its end

  def finish(self, env_index: int, acc: TrialAccumulator, outcome: Outcome) -> None:
    del env_index
    append_record(self.records_path, acc.record(outcome, self.step_dt))
    if acc.trajectory is not None:
      save_trajectory(self.trajectory_dir, acc, outcome)
