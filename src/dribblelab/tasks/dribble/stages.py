"""Curriculum stages and evaluation conditions, as rows of one table.

Adding a stage or a condition is one new row here; :func:`make_dribble_env_cfg`
turns any row into an environment. Distances are in metres, angles in radians,
speeds in m/s. Bearings are measured from the robot's heading (ball) or from the
robot-to-ball direction (target).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dribblelab.spec import CONDITIONS as CONDITION_NAMES
from dribblelab.spec import (
  HORIZON_S,
  OBSTACLE_MODE_IDS,
  SUCCESS_RADIUS_M,
  ObstacleMode,
)

__all__ = ["OBSTACLE_MODE_IDS", "ObstacleMode"]


@dataclass(frozen=True)
class SceneParams:
  """What one episode's scene is drawn from."""

  ball_distance: tuple[float, float]
  """Initial robot-to-ball distance range."""
  ball_bearing: tuple[float, float]
  """Ball bearing relative to the robot's heading."""
  target_distance: tuple[float, float]
  """Ball-to-target distance range."""
  target_bearing: tuple[float, float]
  """Target bearing relative to the robot-to-ball direction."""
  obstacle_mode: ObstacleMode
  """The obstacle of every episode, unless ``obstacle_mix`` is set."""
  obstacle_mix: tuple[float, float, float] | None = None
  """Per-episode probabilities of (absent, static, attacker). When set, each episode
  draws its obstacle mode from it and ``obstacle_mode`` is not read; the draw comes
  after every other one, so the scenes of single-mode rows are unchanged."""
  blocker_fraction: tuple[float, float] = (0.35, 0.65)
  """Static blocker: position along the ball-to-target segment (0 ball, 1 target)."""
  blocker_lateral: tuple[float, float] = (-0.3, 0.3)
  """Static blocker: offset across the ball-to-target line."""
  attacker_fraction: tuple[float, float] = (0.5, 0.9)
  """Attacker spawn: position along the ball-to-target segment."""
  attacker_lateral: tuple[float, float] = (0.6, 1.2)
  """Attacker spawn: distance beside the line (side drawn at random)."""
  attacker_speed: tuple[float, float] = (0.1, 0.4)
  """Attacker chase speed, drawn once per episode (the paper's range)."""
  ball_speed_command: tuple[float, float] = (0.5, 0.8)
  """Commanded ball speed toward the target, drawn once per episode."""
  ball_lost_distance: float = 2.0
  """Robot-ball distance above which the episode ends as ball lost."""

  def __post_init__(self) -> None:
    mix = self.obstacle_mix
    if mix is not None and (min(mix) < 0.0 or not math.isclose(sum(mix), 1.0)):
      raise ValueError(
        f"obstacle_mix {mix} must be three non-negative probabilities summing to 1."
      )


_NEAR_BALL = dict(ball_distance=(0.35, 0.6), ball_bearing=(-0.3, 0.3))
_TARGET = dict(target_distance=(3.0, 5.0), target_bearing=(-math.pi / 3, math.pi / 3))

STAGES: dict[int, SceneParams] = {
  # Stage 0: ball far, no obstacle. The ball starts up to 3 m away, so the
  # ball-lost limit is raised to 4 m to leave room for the approach.
  0: SceneParams(
    ball_distance=(1.0, 3.0),
    ball_bearing=(-math.pi / 2, math.pi / 2),
    obstacle_mode="absent",
    ball_lost_distance=4.0,
    **_TARGET,
  ),
  1: SceneParams(obstacle_mode="absent", **_NEAR_BALL, **_TARGET),
  2: SceneParams(obstacle_mode="static", **_NEAR_BALL, **_TARGET),
  3: SceneParams(obstacle_mode="attacker", **_NEAR_BALL, **_TARGET),
}

WALK_SCENE = SceneParams(
  # The walking stage has no ball to play: it is parked far beyond where a walk of
  # one episode can reach, and no term of that task reads it.
  ball_distance=(40.0, 45.0),
  ball_bearing=(-math.pi, math.pi),
  obstacle_mode="absent",
  ball_lost_distance=math.inf,
  **_TARGET,
)

DEPTH_SCENE = SceneParams(
  # Phase 2 meets the three evaluation conditions in equal shares: the report
  # weighs them equally, and the module must learn what "no obstacle" and a still
  # blocker look like, not only a moving attacker.
  obstacle_mode="attacker",
  obstacle_mix=(1 / 3, 1 / 3, 1 / 3),
  **_NEAR_BALL,
  **_TARGET,
)

ROBUST_SCENE = SceneParams(
  # The robust fine-tune of stage 3 (our addition, not the paper's): all three
  # conditions, the static blocker twice as often as either other, because it is
  # where the privileged policy falls furthest short of the paper (60% against 96%)
  # and stage 3 itself trains against the attacker only.
  obstacle_mode="attacker",
  obstacle_mix=(0.25, 0.5, 0.25),
  **_NEAR_BALL,
  **_TARGET,
)

CONDITIONS: dict[str, SceneParams] = {
  "no_obstacle": SceneParams(obstacle_mode="absent", **_NEAR_BALL, **_TARGET),
  "static": SceneParams(obstacle_mode="static", **_NEAR_BALL, **_TARGET),
  "attacker": SceneParams(obstacle_mode="attacker", **_NEAR_BALL, **_TARGET),
}
assert tuple(CONDITIONS) == CONDITION_NAMES, "one row per condition of dribblelab.spec"
CONDITION_TASK_IDS: dict[str, str] = {
  "no_obstacle": "Dribble-T1-Eval-NoObstacle",
  "static": "Dribble-T1-Eval-Static",
  "attacker": "Dribble-T1-Eval-Attacker",
}

SUCCESS_RADIUS = SUCCESS_RADIUS_M
"""Ball-target distance that counts as reaching the target (the paper)."""
EPISODE_LENGTH_S = HORIZON_S
"""Trial timeout (the paper)."""
FALL_HEIGHT = 0.35
"""Trunk height below which the robot counts as fallen."""
FALL_TILT_RAD = math.radians(60.0)
"""Trunk tilt above which the robot counts as fallen."""


def stage_task_id(stage: int) -> str:
  return f"Dribble-T1-Stage{stage}"


DEPTH_TASK_ID = "Dribble-T1-Depth"
ROBUST_TASK_ID = "Dribble-T1-Robust"
"""Stage 3's robust fine-tune: ROBUST_SCENE, the actor's privileged inputs with
errors of the visual module's kind (``mdp.privileged_errors``)."""
ROBUST_MODULE_TASK_ID = "Dribble-T1-Robust-Module"
"""The robust fine-tune with a frozen phase-2 module in the loop: ROBUST_SCENE, the
head camera, the actor's privileged inputs as the module estimates them from depth
(``mdp.module_estimate``) and the head aimed from its ball estimate."""
WALK_TASK_ID = "Dribble-T1-Walk"
"""Locomotion before stage 0: velocity commands, the same actor layout, no ball."""
