"""The head law of the sidecar: aim the camera at the module's ball estimate while
it sees the ball, sweep in search of it otherwise; rate-limited, within the head
joints' limits. The same law the simulator's head controller ran in training and
evaluation (``tasks/dribble/mdp/actions.py``), in numpy."""

from __future__ import annotations

import math

import numpy as np

from dribblelab.robot.sidecar import HeadLawParams


class HeadLaw:
  def __init__(self, params: HeadLawParams, low: np.ndarray, high: np.ndarray) -> None:
    self.params = params
    self.low, self.high = low, high
    self.reset()

  def reset(self) -> None:
    """A new episode: the reset pose, and searching from the sweep's start."""
    self.target = np.array([self.params.reset_yaw_rad, self.params.reset_pitch_rad])
    self.search_phase = 0.0

  def aim(self, ball_pos_b: np.ndarray) -> np.ndarray:
    """(yaw, pitch) that point the head at a trunk-frame point; positive pitch
    turns the camera down."""
    rel = ball_pos_b - self.params.pivot_in_trunk_m
    yaw = math.atan2(rel[1], rel[0])
    pitch = math.atan2(-rel[2], math.hypot(rel[0], rel[1]))
    return np.array([yaw, pitch])

  def step(self, ball_pos_b: np.ndarray, visible: bool, dt: float) -> np.ndarray:
    """The head's joint targets for this control step."""
    if visible:
      # Positive pitch turns the camera down: aiming above the ball subtracts.
      goal = self.aim(ball_pos_b) - np.array([0.0, self.params.aim_pitch_offset_rad])
    else:
      # The sweep's clock runs only while searching.
      self.search_phase += dt / self.params.search_period_s
      yaw = self.params.search_amplitude_rad * math.sin(2 * math.pi * self.search_phase)
      goal = np.array([yaw, self.params.search_pitch_rad])
    max_step = self.params.rate_limit_rad_s * dt
    self.target = np.clip(
      self.target + np.clip(goal - self.target, -max_step, max_step),
      self.low,
      self.high,
    )
    return self.target.copy()
