"""The task's protocol facts, shared by the tasks and by evaluation.

Conditions, radii, the horizon, obstacle modes, the privileged observation's
layout and the blocked predicate. This module imports nothing heavy (no torch, no
simulator): :func:`is_blocked` works on numpy arrays and torch tensors alike.
"""

from __future__ import annotations

from typing import Any, Literal, get_args

Condition = Literal["no_obstacle", "static", "attacker"]
CONDITIONS: tuple[Condition, ...] = get_args(Condition)
"""The paper's evaluation conditions, in its table order."""
SEGMENTS: tuple[str, ...] = ("all", "unblocked", "blocked")
"""Time-step subsets of the velocity diagnostic."""
HORIZON_S = 30.0
"""Trial timeout; failed trials count at this time in T2T-C (the paper)."""
SUCCESS_RADIUS_M = 0.75
"""Ball-target distance that counts as reaching the target (the paper)."""

AvoidanceName = Literal["paper", "gated", "detour", "masked"]
"""Named obstacle-avoidance variants of stages 2-3 (``tasks.dribble.avoidance``):
``paper`` is the paper's 25 reward terms and our imitation term, unchanged."""
AVOIDANCE_NAMES: tuple[AvoidanceName, ...] = get_args(AvoidanceName)

ObstacleMode = Literal["absent", "static", "attacker"]
OBSTACLE_MODE_IDS: dict[str, int] = {"absent": 0, "static": 1, "attacker": 2}
"""Integer id of each obstacle mode, as the scene sampler stores it."""
ATTACKER_MODE = OBSTACLE_MODE_IDS["attacker"]

PRIVILEGED_LAYOUT: dict[str, int] = {
  "ball_pos": 3,
  "ball_vel": 3,
  "obstacle_pos": 2,
  "obstacle_vel": 2,
  "obstacle_present": 1,
}
"""Terms of the privileged group, in order, with their sizes (the task's
``_privileged_terms``; a test holds the two together)."""
OBSTACLE_TERMS = ("obstacle_pos", "obstacle_vel", "obstacle_present")
"""The privileged terms that describe the obstacle; all read 0 when it is absent."""


def privileged_slice(name: str) -> slice:
  """Where term ``name`` lies in the privileged observation's last axis."""
  start = 0
  for term, dim in PRIVILEGED_LAYOUT.items():
    if term == name:
      return slice(start, start + dim)
    start += dim
  raise KeyError(
    f"'{name}' is not a privileged term; the terms are {list(PRIVILEGED_LAYOUT)}."
  )


BALL_POS = privileged_slice("ball_pos")
BALL_VEL = privileged_slice("ball_vel")
OBSTACLE_POS = privileged_slice("obstacle_pos")
OBSTACLE_VEL = privileged_slice("obstacle_vel")
OBSTACLE_PRESENT = privileged_slice("obstacle_present")

BLOCK_FORWARD_M = 2.0
"""An obstacle blocks only within this forward distance ahead of the ball."""
BLOCK_LATERAL_M = 0.75
"""An obstacle blocks only within this distance of the ball-to-target line."""


def is_blocked(
  ball_xy: Any, target_xy: Any, obstacle_xy: Any, present: Any = None
) -> Any:
  """The paper's blocked predicate, batched over the leading axes.

  A step is blocked when an active obstacle lies ahead of the ball along the
  ball-to-target direction (forward > 0), before the target (forward < the
  ball-target distance), within 2.0 m forward (inclusive) and within 0.75 m of the
  ball-to-target line (inclusive).

  Works on numpy arrays and torch tensors alike ([..., 2] inputs, [...] boolean
  output). ``present`` (boolean [...]) marks active obstacles; None means all are.
  A ball already on its target has no direction and is never blocked.
  """
  to_target = target_xy - ball_xy
  to_obstacle = obstacle_xy - ball_xy
  distance = (to_target**2).sum(-1) ** 0.5
  has_direction = distance > 1e-9
  safe_distance = distance + (~has_direction) * 1.0
  forward = (to_obstacle * to_target).sum(-1) / safe_distance
  cross = (
    to_target[..., 0] * to_obstacle[..., 1] - to_target[..., 1] * to_obstacle[..., 0]
  )
  lateral = abs(cross) / safe_distance
  blocked = (
    has_direction
    & (forward > 0)
    & (forward <= BLOCK_FORWARD_M)
    & (forward < distance)
    & (lateral <= BLOCK_LATERAL_M)
  )
  if present is not None:
    blocked = blocked & present
  return blocked
