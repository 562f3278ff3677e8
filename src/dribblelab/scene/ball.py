"""A size-5 soccer ball: a free body with rolling friction."""

from __future__ import annotations

import mujoco
from mjlab.entity import EntityCfg

from dribblelab.scene.collision_bits import DYNAMIC_CONAFFINITY, GROUND_BIT

BALL_RADIUS = 0.11
"""FIFA size 5: circumference 68-70 cm."""
BALL_MASS = 0.43
"""FIFA size 5: 410-450 g."""
BALL_SLIDING_FRICTION = 0.5
BALL_TORSIONAL_FRICTION = 0.005
BALL_ROLLING_FRICTION = 0.01
"""Rolling resistance length in metres. A rolling ball decelerates at
mu_r * g / (r * (1 + I / (m r^2))) = 0.01 * 9.81 / (0.11 * 5/3) = 0.54 m/s^2, the
order measured for a ball rolling on grass or artificial turf."""
BALL_BODY = "ball"
BALL_GEOM = "ball_geom"


def shell_inertia(mass: float = BALL_MASS, radius: float = BALL_RADIUS) -> float:
  """A thin spherical shell: I = 2/3 m r^2."""
  return 2.0 / 3.0 * mass * radius**2


def build_ball_spec() -> mujoco.MjSpec:
  spec = mujoco.MjSpec()
  body = spec.worldbody.add_body(name=BALL_BODY)
  body.add_freejoint(name="ball_joint")
  inertia = shell_inertia()
  body.mass = BALL_MASS
  body.inertia = (inertia, inertia, inertia)
  body.explicitinertial = True
  body.add_geom(
    name=BALL_GEOM,
    type=mujoco.mjtGeom.mjGEOM_SPHERE,
    size=(BALL_RADIUS, 0.0, 0.0),
    # condim 6: sliding, torsional and rolling friction, so the ball rolls and slows.
    condim=6,
    friction=(BALL_SLIDING_FRICTION, BALL_TORSIONAL_FRICTION, BALL_ROLLING_FRICTION),
    contype=GROUND_BIT,
    conaffinity=DYNAMIC_CONAFFINITY,
    rgba=(0.95, 0.95, 0.95, 1.0),
    group=0,
  )
  return spec


def get_ball_cfg() -> EntityCfg:
  return EntityCfg(
    spec_fn=build_ball_spec,
    init_state=EntityCfg.InitialStateCfg(pos=(0.5, 0.0, BALL_RADIUS)),
  )
