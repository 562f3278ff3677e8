"""Our Booster T1 model: MjSpec assembly, PD actuators, joint groups, head camera.

The model is built from the figures in :mod:`dribblelab.robots.t1_figures`. The
collision geometry is all primitives and sits in geom group 0, so the same geoms
serve physics and depth rendering; there are no visual meshes.
"""

from __future__ import annotations

import functools
import math

import mujoco
import numpy as np
from mjlab.actuator import BuiltinPositionActuatorCfg
from mjlab.entity import EntityArticulationInfoCfg, EntityCfg
from mjlab.utils.spec_config import CollisionCfg

from dribblelab.robots import t1_figures as fig
from dribblelab.scene.collision_bits import DYNAMIC_CONAFFINITY, GROUND_BIT

##
# Names other modules rely on (one place, no literals elsewhere).
##

TRUNK_BODY = "Trunk"
HEAD_BODY = "H2"
FOOT_BODIES = ("left_foot_link", "right_foot_link")
FOOT_SITES = ("left_foot", "right_foot")
IMU_SITE = "imu"
HEAD_CAMERA = "head_depth"
CHASE_CAMERA = "chase"
"""A third-person camera that follows the trunk (for videos), world-aligned."""
CHASE_OFFSET = (-2.4, -2.4, 1.8)
HEAD_JOINTS = ("AAHead_yaw", "Head_pitch")
ALL_JOINTS: tuple[str, ...] = tuple(b.joint.name for b in fig.BODIES if b.joint)
BODY_JOINTS: tuple[str, ...] = tuple(j for j in ALL_JOINTS if j not in HEAD_JOINTS)
"""The 21 joints the policy acts on (arms, waist, legs), in model order."""
ARM_JOINT_PATTERN = r".*(Shoulder|Elbow).*"
LEG_JOINT_PATTERN = r".*(Hip|Knee|Ankle).*"
SENSOR_GYRO = "imu_ang_vel"
SENSOR_VELOCIMETER = "imu_lin_vel"
SENSOR_ANGMOM = "root_angmom"

##
# Head camera (the T1 carries a depth camera in the head, H2).
##

DEPTH_HEIGHT = 108
DEPTH_WIDTH = 192
DEPTH_FOVY_DEG = 58.0
"""Vertical field of view of an Intel RealSense D455-class depth camera."""
CAMERA_POS_IN_HEAD = (0.095, 0.0, 0.11)
"""Just in front of the head's collision sphere (centre x=0.01, radius 0.08), so
the camera never renders the inside of its own head."""
CAMERA_PITCH_IN_HEAD_RAD = 0.0
"""Mount pitch below the head's x axis; the head pitch joint does the aiming."""


def depth_focal_px() -> float:
  """Focal length of the head camera in pixels (square pixels, centred axis)."""
  return (DEPTH_HEIGHT / 2) / math.tan(math.radians(DEPTH_FOVY_DEG) / 2)


##
# PD gains.
##

SATURATION_ERROR_RAD = 0.25
"""Tracking error at which a joint's PD torque reaches its torque limit.

kp = torque_limit / 0.25 rad gives leg gains of 120-240 N m/rad, stiff enough to
carry 31.6 kg through a stride, while the 0.25 rad action scale below lets one unit
of action command the full torque. This is the same 0.25 factor mjlab uses for the
G1 action scale (0.25 * effort / stiffness)."""
DAMPING_RATIO = 1.0
"""Critical damping on each joint's effective inertia at the home pose."""
ACTION_SCALE_RAD = SATURATION_ERROR_RAD


def _quat_from_pitch(pitch: float) -> tuple[float, float, float, float]:
  return (math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0)


def _camera_quat() -> np.ndarray:
  """A MuJoCo camera looks along its -z with +y up: point -z along the head's +x."""
  look_forward = np.zeros(4)
  # x_cam = -y_head, y_cam = +z_head  =>  -z_cam = +x_head.
  mat = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
  mujoco.mju_mat2Quat(look_forward, mat.flatten())
  tilt = np.array(_quat_from_pitch(CAMERA_PITCH_IN_HEAD_RAD))
  out = np.zeros(4)
  mujoco.mju_mulQuat(out, tilt, look_forward)
  return out


def _look_at_quat(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
  """Orientation of a camera at ``eye`` looking at ``target`` with +z up."""
  forward = (target - eye) / np.linalg.norm(target - eye)
  right = np.cross(forward, np.array([0.0, 0.0, 1.0]))
  right /= np.linalg.norm(right)
  up = np.cross(right, forward)
  # Camera axes in the parent frame: x right, y up, z backward.
  mat = np.stack([right, up, -forward], axis=1)
  quat = np.zeros(4)
  mujoco.mju_mat2Quat(quat, mat.flatten())
  return quat


_GEOM_TYPES = {
  "box": mujoco.mjtGeom.mjGEOM_BOX,
  "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
  "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
}


def build_t1_spec() -> mujoco.MjSpec:
  """Assemble the T1 from the figures table: bodies, joints, collision geoms, sites,
  the head camera and the IMU sensors. Actuators are added by mjlab from
  :data:`T1_ARTICULATION`."""
  spec = mujoco.MjSpec()
  spec.compiler.degree = False  # The figures are in radians; MjSpec defaults to deg.
  bodies: dict[str, mujoco.MjsBody] = {}
  for row in fig.BODIES:
    parent = bodies[row.parent] if row.parent else spec.worldbody
    body = parent.add_body(name=row.name, pos=row.pos, quat=row.quat)
    body.ipos = row.inertial_pos
    body.iquat = row.inertial_quat
    body.mass = row.mass
    body.inertia = row.diag_inertia
    body.explicitinertial = True
    if not row.parent:
      body.add_freejoint(name="floating_base_joint")
    elif row.joint is not None:
      body.add_joint(
        name=row.joint.name,
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=row.joint.axis,
        range=row.joint.range,
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        actfrcrange=(-row.joint.torque_limit, row.joint.torque_limit),
        actfrclimited=mujoco.mjtLimited.mjLIMITED_TRUE,
        frictionloss=fig.JOINT_FRICTIONLOSS,
        armature=fig.JOINT_ARMATURE,
      )
    for i, geom in enumerate(row.collision_geoms):
      size = list(geom.size) + [0.0] * (3 - len(geom.size))
      body.add_geom(
        name=f"{row.name}_collision{i}",
        type=_GEOM_TYPES[geom.type],
        size=size,
        pos=geom.pos,
        quat=geom.quat,
        rgba=(0.45, 0.47, 0.5, 1.0),
        group=0,
      )
    bodies[row.name] = body

  bodies[TRUNK_BODY].add_site(name=IMU_SITE, pos=(0.0, 0.0, 0.0), group=5)
  for site_name, foot in zip(FOOT_SITES, FOOT_BODIES, strict=True):
    # Centre of the sole: the foot box spans z in [-0.03, 0] around x = 0.01.
    bodies[foot].add_site(name=site_name, pos=(0.01, 0.0, -0.03), group=5)
  bodies[HEAD_BODY].add_camera(
    name=HEAD_CAMERA,
    pos=CAMERA_POS_IN_HEAD,
    quat=_camera_quat(),
    fovy=DEPTH_FOVY_DEG,
  )
  bodies[TRUNK_BODY].add_camera(
    name=CHASE_CAMERA,
    mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM,
    pos=CHASE_OFFSET,
    quat=_look_at_quat(np.array(CHASE_OFFSET), np.zeros(3)),
    fovy=50.0,
  )
  spec.add_sensor(
    name=SENSOR_GYRO,
    type=mujoco.mjtSensor.mjSENS_GYRO,
    objtype=mujoco.mjtObj.mjOBJ_SITE,
    objname=IMU_SITE,
  )
  spec.add_sensor(
    name=SENSOR_VELOCIMETER,
    type=mujoco.mjtSensor.mjSENS_VELOCIMETER,
    objtype=mujoco.mjtObj.mjOBJ_SITE,
    objname=IMU_SITE,
  )
  spec.add_sensor(
    name=SENSOR_ANGMOM,
    type=mujoco.mjtSensor.mjSENS_SUBTREEANGMOM,
    objtype=mujoco.mjtObj.mjOBJ_BODY,
    objname=TRUNK_BODY,
  )
  return spec


@functools.lru_cache(maxsize=1)
def effective_joint_inertia() -> dict[str, float]:
  """Diagonal of the joint-space mass matrix at the home pose (armature included).

  This is the inertia each joint's PD loop moves when the rest of the robot holds
  still, the standard single-joint approximation for choosing gains.
  """
  model = build_t1_spec().compile()
  data = mujoco.MjData(model)
  data.qpos[2] = fig.HOME_ROOT_HEIGHT
  for name, value in fig.HOME_JOINT_POS.items():
    data.qpos[model.joint(name).qposadr[0]] = value
  mujoco.mj_forward(model, data)
  full = np.zeros((model.nv, model.nv))
  mujoco.mj_fullM(model, data, full)
  dofs = {name: int(model.joint(name).dofadr[0]) for name in ALL_JOINTS}
  return {name: float(full[d, d]) for name, d in dofs.items()}


def joint_gains() -> dict[str, tuple[float, float, float]]:
  """(kp, kd, torque limit) per joint, from the rules above."""
  inertia = effective_joint_inertia()
  gains = {}
  for row in fig.BODIES:
    if row.joint is None:
      continue
    limit = row.joint.torque_limit
    kp = limit / SATURATION_ERROR_RAD
    kd = 2.0 * DAMPING_RATIO * math.sqrt(kp * inertia[row.joint.name])
    gains[row.joint.name] = (kp, kd, limit)
  return gains


def _actuator_cfgs() -> tuple[BuiltinPositionActuatorCfg, ...]:
  return tuple(
    BuiltinPositionActuatorCfg(
      target_names_expr=(f"^{name}$",),
      stiffness=kp,
      damping=kd,
      effort_limit=limit,
      armature=fig.JOINT_ARMATURE,
    )
    for name, (kp, kd, limit) in joint_gains().items()
  )


HOME_KEYFRAME = EntityCfg.InitialStateCfg(
  pos=(0.0, 0.0, fig.HOME_ROOT_HEIGHT),
  joint_pos=dict(fig.HOME_JOINT_POS),
  joint_vel={".*": 0.0},
)

# Feet are the only geoms that touch the ground by design: they get condim 3 and
# priority so their friction wins; the other robot geoms collide with condim 1.
# Self-collisions stay on (the paper penalises them).
T1_COLLISION = CollisionCfg(
  geom_names_expr=(".*_collision\\d+",),
  contype=GROUND_BIT,
  conaffinity=DYNAMIC_CONAFFINITY,
  condim={r"^(left|right)_foot_link_collision\d+$": 3, ".*": 1},
  priority={r"^(left|right)_foot_link_collision\d+$": 1, ".*": 0},
  friction={r"^(left|right)_foot_link_collision\d+$": (0.8,)},
)


def get_t1_robot_cfg() -> EntityCfg:
  """A fresh T1 entity config (a new instance each call, as mjlab's G1 does)."""
  return EntityCfg(
    init_state=HOME_KEYFRAME,
    collisions=(T1_COLLISION,),
    spec_fn=build_t1_spec,
    articulation=EntityArticulationInfoCfg(
      actuators=_actuator_cfgs(), soft_joint_pos_limit_factor=0.9
    ),
    sort_actuators=True,
  )
