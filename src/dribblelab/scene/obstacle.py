"""The opponent stand-in: a kinematic (mocap) capsule of a robot's size.

A capsule rather than a cylinder: MuJoCo Warp gives cylinder-cylinder and
cylinder-box pairs a single contact point, and the T1's limbs are cylinders and
boxes. The capsule's straight part runs from the ground to OBSTACLE_HEIGHT; its
lower cap lies below the ground, which it never touches (see collision_bits).
"""

from __future__ import annotations

import mujoco
from mjlab.entity import EntityCfg

from dribblelab.scene.collision_bits import OBSTACLE_BIT

OBSTACLE_RADIUS = 0.22
"""About a humanoid opponent's half shoulder width."""
OBSTACLE_HEIGHT = 1.2
"""The T1's own height."""
OBSTACLE_PARK_XY = (0.0, 60.0)
"""Env-local position of an absent obstacle: far beyond any scene."""
OBSTACLE_BODY = "obstacle"
OBSTACLE_GEOM = "obstacle_geom"


def build_obstacle_spec() -> mujoco.MjSpec:
  spec = mujoco.MjSpec()
  body = spec.worldbody.add_body(name=OBSTACLE_BODY, mocap=True)
  body.add_geom(
    name=OBSTACLE_GEOM,
    type=mujoco.mjtGeom.mjGEOM_CAPSULE,
    size=(OBSTACLE_RADIUS, OBSTACLE_HEIGHT / 2, 0.0),
    pos=(0.0, 0.0, OBSTACLE_HEIGHT / 2),
    contype=OBSTACLE_BIT,
    conaffinity=0,
    rgba=(0.85, 0.25, 0.2, 1.0),
    group=0,
  )
  return spec


def get_obstacle_cfg() -> EntityCfg:
  return EntityCfg(
    spec_fn=build_obstacle_spec,
    init_state=EntityCfg.InitialStateCfg(pos=(*OBSTACLE_PARK_XY, 0.0)),
  )
