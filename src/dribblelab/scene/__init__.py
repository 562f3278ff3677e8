"""The ball and the obstacle entities.

mjlab is imported first, for the reason given in :mod:`dribblelab.robots`.
"""

import mjlab  # noqa: F401

from dribblelab.scene.ball import BALL_MASS, BALL_RADIUS, get_ball_cfg
from dribblelab.scene.obstacle import (
  OBSTACLE_HEIGHT,
  OBSTACLE_PARK_XY,
  OBSTACLE_RADIUS,
  get_obstacle_cfg,
)

__all__ = [
  "BALL_MASS",
  "BALL_RADIUS",
  "OBSTACLE_HEIGHT",
  "OBSTACLE_PARK_XY",
  "OBSTACLE_RADIUS",
  "get_ball_cfg",
  "get_obstacle_cfg",
]
