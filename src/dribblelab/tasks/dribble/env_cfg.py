"""One factory for every dribbling variant: stages 0-3, the depth task, the
evaluation conditions. Rewards, with the paper's weights, are in one table here."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from mjlab.envs import ManagerBasedRlEnvCfg
from mjlab.envs import mdp as envs_mdp
from mjlab.envs.mdp.actions import JointPositionActionCfg
from mjlab.managers.event_manager import EventTermCfg
from mjlab.managers.metrics_manager import MetricsTermCfg
from mjlab.managers.observation_manager import ObservationGroupCfg, ObservationTermCfg
from mjlab.managers.reward_manager import RewardTermCfg
from mjlab.managers.scene_entity_config import SceneEntityCfg
from mjlab.managers.termination_manager import TerminationTermCfg
from mjlab.scene import SceneCfg
from mjlab.sensor import CameraSensorCfg, ContactMatch, ContactSensorCfg
from mjlab.sim import MujocoCfg, SimulationCfg
from mjlab.tasks.velocity import mdp as velocity_mdp
from mjlab.terrains import TerrainEntityCfg
from mjlab.utils.noise import UniformNoiseCfg as Unoise
from mjlab.utils.spec_config import MaterialCfg, TextureCfg
from mjlab.viewer import ViewerConfig

from dribblelab.errors import DribbleError
from dribblelab.robots import t1
from dribblelab.scene.ball import get_ball_cfg
from dribblelab.scene.obstacle import get_obstacle_cfg
from dribblelab.spec import CONTROL_DT_S
from dribblelab.tasks.dribble import stages
from dribblelab.tasks.dribble.mdp import (
  actions,
  commands,
  events,
  geometry,
  metrics,
  observations,
  rewards,
  terminations,
)
from dribblelab.tasks.dribble.mdp.module_estimate import module_estimate
from dribblelab.tasks.dribble.mdp.privileged_errors import (
  PrivilegedErrors,
  perturbed_privileged,
)

PHYSICS_DT_S = 0.005
"""MuJoCo's step; the policy acts every CONTROL_DT_S (4 physics steps)."""
DEPTH_SENSOR = "head_depth"
HEAD_GROUP = "head"
"""The head joint angles the visual module reads (the head's encoders)."""
VISIBILITY_GROUP = "ball_visible"
"""Whether the ball is in the camera's view: phase 2's target, never an input."""
CHASE_SENSOR = "chase_rgb"
VIDEO_HEIGHT = 240
VIDEO_WIDTH = 320
DEPTH_NEAR_M = 0.1
DEPTH_FAR_M = 6.0
"""Depth is clipped to [0.1, 6] m and divided by 6: beyond 6 m a D455-class
camera's depth error grows past the size of the ball."""
DEPTH_STRIDES = (1, 2, 3, 4)
"""Strides phase 2's training (and `dribble bench`) may render the head camera at:
each divides its 108 x 192 pixels, and at 4 (27 x 48 rays) the ball 3 m ahead
spans about 2 rays."""


@dataclass
class HeadDepthCameraCfg(CameraSensorCfg):
  """mjlab's camera config for the head depth camera, with the stride MuJoCo C's
  renderer casts its rays at (``sim.raycast_depth.DepthCamera.stride``): the frames
  stay 108 x 192, MuJoCo Warp's camera ignores it (and the commands refuse it)."""

  render_stride: int = 1


def require_depth_stride(stride: int) -> None:
  if stride not in DEPTH_STRIDES:
    raise DribbleError(
      f"--depth-stride {stride}: choose one of {', '.join(map(str, DEPTH_STRIDES))} "
      "(each divides the camera's 108 x 192 pixels)."
    )


def set_depth_stride(cfg: ManagerBasedRlEnvCfg, stride: int) -> None:
  """Render ``cfg``'s head depth camera with one ray per ``stride`` x ``stride``
  block of pixels (issue 28: fewer rays, the CNN's input the same size)."""
  require_depth_stride(stride)
  if not any(isinstance(s, HeadDepthCameraCfg) for s in cfg.scene.sensors):
    if stride == 1:
      return
    raise DribbleError("--depth-stride applies only to a task with the head camera.")
  cfg.scene.sensors = tuple(
    replace(s, render_stride=stride) if isinstance(s, HeadDepthCameraCfg) else s
    for s in cfg.scene.sensors
  )


GRASS_CHECKER = TextureCfg(
  name="grass",
  type="2d",
  builtin="checker",
  mark="edge",
  rgb1=(1.0, 1.0, 1.0),
  rgb2=(0.8, 0.8, 0.8),
  markrgb=(1.0, 1.0, 1.0),
  width=300,
  height=300,
)
"""Half-metre squares (a 2 x 2 checker per metre) with light edges: in a video from
a camera that follows the robot they are what shows it moving."""
GRASS = MaterialCfg(
  name="groundplane",
  rgba=(0.35, 0.55, 0.3, 1.0),
  texuniform=True,
  texrepeat=(1.0, 1.0),
  texture="grass",
  geom_names_expr=("terrain$",),
)
"""The ground plane, grass green (the checker tints it, and untextured renders show
the tint alone) so the white ball stands out in videos."""
SWING_HEIGHT_M = 0.08
"""Peak sole height of a step: the swing reward's arc and the landing penalty's
target (clears grass and a rolling ball's contact patch without a high march)."""
BODY_JOINTS = SceneEntityCfg("robot", joint_names=t1.BODY_JOINTS, preserve_order=True)
HEAD_JOINTS = SceneEntityCfg("robot", joint_names=t1.HEAD_JOINTS, preserve_order=True)
FEET_SITES = SceneEntityCfg("robot", site_names=t1.FOOT_SITES, preserve_order=True)
# Bodies that carry collision geoms, feet excluded (non-foot ball contact).
NON_FOOT_BODIES = (
  "Trunk",
  "H2",
  "AL3",
  "left_hand_link",
  "AR3",
  "right_hand_link",
  "Hip_Yaw_Left",
  "Shank_Left",
  "Hip_Yaw_Right",
  "Shank_Right",
)


def _contact_sensors() -> tuple[ContactSensorCfg, ...]:
  robot_tree = ContactMatch(mode="subtree", pattern=t1.TRUNK_BODY, entity="robot")
  obstacle = ContactMatch(mode="body", pattern="obstacle", entity="obstacle")
  ball = ContactMatch(mode="body", pattern="ball", entity="ball")
  return (
    ContactSensorCfg(
      name="feet_ground_contact",
      primary=ContactMatch(mode="body", pattern=t1.FOOT_BODIES, entity="robot"),
      secondary=ContactMatch(mode="body", pattern="terrain"),
      fields=("found", "force"),
      reduce="netforce",
      track_air_time=True,
    ),
    ContactSensorCfg(
      name="foot_foot_contact",
      primary=ContactMatch(mode="body", pattern=t1.FOOT_BODIES[0], entity="robot"),
      secondary=ContactMatch(mode="body", pattern=t1.FOOT_BODIES[1], entity="robot"),
      fields=("found",),
    ),
    ContactSensorCfg(
      name="nonfoot_ball_contact",
      primary=ContactMatch(mode="body", pattern=NON_FOOT_BODIES, entity="robot"),
      secondary=ball,
      fields=("found",),
    ),
    ContactSensorCfg(
      name="robot_obstacle_contact",
      primary=robot_tree,
      secondary=obstacle,
      fields=("found",),
    ),
    ContactSensorCfg(
      name="ball_obstacle_contact",
      primary=ball,
      secondary=obstacle,
      fields=("found",),
    ),
    ContactSensorCfg(
      name="self_collision",
      primary=robot_tree,
      secondary=robot_tree,
      fields=("found", "force"),
      reduce="none",
      history_length=4,
    ),
  )


def _actor_terms() -> dict[str, ObservationTermCfg]:
  """The deployable proprioception, in the paper's order (73 values)."""
  return {
    "base_ang_vel": ObservationTermCfg(
      func=envs_mdp.builtin_sensor,
      params={"sensor_name": f"robot/{t1.SENSOR_GYRO}"},
      noise=Unoise(n_min=-0.2, n_max=0.2),
    ),
    "projected_gravity": ObservationTermCfg(
      func=envs_mdp.projected_gravity, noise=Unoise(n_min=-0.05, n_max=0.05)
    ),
    "joint_pos": ObservationTermCfg(
      func=envs_mdp.joint_pos_rel,
      params={"asset_cfg": BODY_JOINTS},
      noise=Unoise(n_min=-0.01, n_max=0.01),
    ),
    "joint_vel": ObservationTermCfg(
      func=envs_mdp.joint_vel_rel,
      params={"asset_cfg": BODY_JOINTS},
      noise=Unoise(n_min=-1.5, n_max=1.5),
    ),
    "actions": ObservationTermCfg(func=envs_mdp.last_action),
    "gait_phase": ObservationTermCfg(
      func=envs_mdp.generated_commands, params={"command_name": "gait"}
    ),
    "ball_velocity_command": ObservationTermCfg(
      func=envs_mdp.generated_commands, params={"command_name": "target"}
    ),
  }


def _privileged_terms() -> dict[str, ObservationTermCfg]:
  """Ball and nearest obstacle in the robot frame, and the presence flag (11)."""
  return {
    name: ObservationTermCfg(func=func)
    for name, func in observations.PRIVILEGED_FUNCS.items()
  }


def _privileged_group(errors: PrivilegedErrors | None) -> ObservationGroupCfg:
  """The actor's privileged inputs: the truth, or with ``errors`` one term that
  perturbs all 11 values together (the robust fine-tune; the critic keeps the
  truth)."""
  if errors is None:
    return ObservationGroupCfg(terms=_privileged_terms(), enable_corruption=False)
  term = ObservationTermCfg(func=perturbed_privileged, params={"errors": errors})
  return ObservationGroupCfg(terms={"perturbed": term}, enable_corruption=False)


def set_phantom_share(env_cfg: ManagerBasedRlEnvCfg, share: float) -> None:
  """Give ``env_cfg``'s perturbed privileged inputs ``share`` phantom obstacles;
  refused on a task whose privileged inputs are the truth."""
  term = env_cfg.observations["privileged"].terms.get("perturbed")
  if term is None:
    raise DribbleError(
      "a phantom share applies only to a task whose privileged inputs carry the "
      "visual module's errors (the robust fine-tune)."
    )
  term.params["errors"] = replace(term.params["errors"], phantom_share=share)


def module_in_loop(cfg: ManagerBasedRlEnvCfg) -> ManagerBasedRlEnvCfg:
  """``cfg`` (a vision task) with the actor's privileged inputs estimated from depth
  by a frozen phase-2 module (``mdp.module_estimate``; its checkpoint is set by
  :func:`set_module_in_loop`), the critic keeping the truth. The depth group goes:
  the module reads the camera itself, and rsl_rl would store every frame of the
  rollout (0.5 GB at 256 envs) for nothing."""
  if "depth" not in cfg.observations:
    raise DribbleError("a module in the loop needs the head camera: a vision task.")
  del cfg.observations["depth"]
  term = ObservationTermCfg(
    func=module_estimate,
    params={
      "checkpoint": None,
      "sensor_name": DEPTH_SENSOR,
      "near": DEPTH_NEAR_M,
      "far": DEPTH_FAR_M,
      "head_joints": HEAD_JOINTS,
    },
  )
  cfg.observations["privileged"] = ObservationGroupCfg(
    terms={"module_estimate": term}, enable_corruption=False
  )
  return cfg


def set_module_in_loop(env_cfg: ManagerBasedRlEnvCfg, checkpoint: str) -> None:
  """Give ``env_cfg``'s module-estimated privileged inputs the phase-2 checkpoint
  whose module estimates them; refused on a task whose inputs are not estimated."""
  term = env_cfg.observations["privileged"].terms.get("module_estimate")
  if term is None:
    raise DribbleError(
      "--module-in-loop applies only to the task whose privileged inputs a phase-2 "
      "module estimates (Dribble-T1-Robust-Module, dribble train --stage robust)."
    )
  term.params["checkpoint"] = str(checkpoint)


def _observations(
  vision: bool, privileged_errors: PrivilegedErrors | None = None
) -> dict[str, ObservationGroupCfg]:
  actor = _actor_terms()
  critic = {
    name: ObservationTermCfg(func=t.func, params=t.params) for name, t in actor.items()
  }
  critic.update(_privileged_terms())
  critic["base_lin_vel"] = ObservationTermCfg(
    func=envs_mdp.builtin_sensor,
    params={"sensor_name": f"robot/{t1.SENSOR_VELOCIMETER}"},
  )
  critic["target_pos"] = ObservationTermCfg(func=observations.target_pos_b)
  critic["foot_contact"] = ObservationTermCfg(
    func=velocity_mdp.foot_contact, params={"sensor_name": "feet_ground_contact"}
  )
  groups = {
    "actor": ObservationGroupCfg(terms=actor, enable_corruption=True),
    "privileged": _privileged_group(privileged_errors),
    "critic": ObservationGroupCfg(terms=critic, enable_corruption=False),
  }
  if vision:
    groups["depth"] = ObservationGroupCfg(
      terms={
        "depth": ObservationTermCfg(
          func=observations.depth_image,
          params={
            "sensor_name": DEPTH_SENSOR,
            "near": DEPTH_NEAR_M,
            "far": DEPTH_FAR_M,
          },
        )
      },
      enable_corruption=False,
    )
    # The home pose of both head joints is 0, so these are the encoder angles.
    groups[HEAD_GROUP] = ObservationGroupCfg(
      terms={
        "head_joint_pos": ObservationTermCfg(
          func=envs_mdp.joint_pos_rel,
          params={"asset_cfg": HEAD_JOINTS},
          noise=Unoise(n_min=-0.01, n_max=0.01),
        )
      },
      enable_corruption=True,
    )
    groups[VISIBILITY_GROUP] = ObservationGroupCfg(
      terms={
        "ball_in_view": ObservationTermCfg(
          func=observations.ball_in_view,
          params={"max_depth": metrics.IN_VIEW_MAX_DEPTH},
        )
      },
      enable_corruption=False,
    )
  return groups


def _rewards() -> dict[str, RewardTermCfg]:
  """The paper's 25 reward terms with exactly its weights (its Table of rewards)."""
  feet = "feet_ground_contact"
  return {
    # Task.
    "ball_velocity_tracking": RewardTermCfg(
      func=rewards.ball_velocity_tracking, weight=3.0, params={"std": 0.5}
    ),
    "ball_speed_tracking": RewardTermCfg(
      func=rewards.ball_speed_tracking, weight=2.0, params={"std": 0.3}
    ),
    "ball_heading_tracking": RewardTermCfg(
      func=rewards.ball_heading_tracking, weight=2.0, params={"std": 0.5}
    ),
    # A potential: 2.5 per metre approached beyond 0.5 m, the middle of the
    # 0.35-0.6 m at which stages 1-3 start with the ball at the feet (see the term).
    "robot_ball_distance": RewardTermCfg(
      func=rewards.robot_ball_distance,
      weight=0.05,
      params={"scale": 50.0, "reach": 0.5},
    ),
    "robot_ball_yaw": RewardTermCfg(
      func=rewards.robot_ball_yaw, weight=2.0, params={"std": 0.6}
    ),
    "ball_target_progress": RewardTermCfg(
      func=rewards.ball_target_progress, weight=2.0
    ),
    "ball_target_reached": RewardTermCfg(func=rewards.ball_target_reached, weight=50.0),
    # Gait.
    "swing_phase": RewardTermCfg(
      func=rewards.swing_phase,
      weight=3.0,
      params={
        "command_name": "gait",
        "swing_height": SWING_HEIGHT_M,
        "std": 0.05,
        "asset_cfg": FEET_SITES,
      },
    ),
    "stance_phase": RewardTermCfg(
      func=rewards.stance_phase,
      weight=2.0,
      params={"sensor_name": feet, "command_name": "gait"},
    ),
    "pose_arms": RewardTermCfg(
      func=envs_mdp.posture,
      weight=1.0,
      params={
        "std": {".*": 0.3},
        "asset_cfg": SceneEntityCfg("robot", joint_names=(t1.ARM_JOINT_PATTERN,)),
      },
    ),
    "pose_legs": RewardTermCfg(
      func=envs_mdp.posture,
      weight=1.0,
      params={
        "std": {".*": 0.5},
        "asset_cfg": SceneEntityCfg("robot", joint_names=(t1.LEG_JOINT_PATTERN,)),
      },
    ),
    "feet_distance": RewardTermCfg(
      func=rewards.feet_distance,
      weight=-6.0,
      params={"min_distance": 0.16, "max_distance": 0.35, "asset_cfg": FEET_SITES},
    ),
    "foot_foot_contact": RewardTermCfg(
      func=rewards.contact_indicator,
      weight=-5.0,
      params={"sensor_name": "foot_foot_contact"},
    ),
    "nonfoot_ball_contact": RewardTermCfg(
      func=rewards.contact_indicator,
      weight=-2.0,
      params={"sensor_name": "nonfoot_ball_contact"},
    ),
    # Obstacles.
    "robot_obstacle_collision": RewardTermCfg(
      func=rewards.contact_indicator,
      weight=-10.0,
      params={"sensor_name": "robot_obstacle_contact"},
    ),
    "ball_obstacle_collision": RewardTermCfg(
      func=rewards.contact_indicator,
      weight=-10.0,
      params={"sensor_name": "ball_obstacle_contact"},
    ),
    # Regularisation (mjlab's locomotion terms where they exist).
    "foot_slip": RewardTermCfg(
      func=rewards.foot_slip,
      weight=-0.1,
      params={"sensor_name": feet, "asset_cfg": FEET_SITES},
    ),
    "upright": RewardTermCfg(
      func=velocity_mdp.upright,
      weight=1.0,
      params={
        "std": math.sqrt(0.2),
        "asset_cfg": SceneEntityCfg("robot", body_names=("Trunk",)),
      },
    ),
    "body_angular_velocity": RewardTermCfg(
      func=velocity_mdp.body_angular_velocity_penalty,
      weight=-0.05,
      params={"asset_cfg": SceneEntityCfg("robot", body_names=("Trunk",))},
    ),
    "angular_momentum": RewardTermCfg(
      func=velocity_mdp.angular_momentum_penalty,
      weight=-0.5,
      params={"sensor_name": f"robot/{t1.SENSOR_ANGMOM}"},
    ),
    "dof_pos_limits": RewardTermCfg(
      func=envs_mdp.joint_pos_limits, weight=-1.0, params={"asset_cfg": BODY_JOINTS}
    ),
    "action_rate_l2": RewardTermCfg(func=envs_mdp.action_rate_l2, weight=-0.1),
    "foot_swing_height": RewardTermCfg(
      func=rewards.foot_swing_height,
      weight=-0.25,
      params={
        "sensor_name": feet,
        "target_height": SWING_HEIGHT_M,
        "asset_cfg": FEET_SITES,
      },
    ),
    "soft_landing": RewardTermCfg(
      func=velocity_mdp.soft_landing, weight=-1e-5, params={"sensor_name": feet}
    ),
    "self_collisions": RewardTermCfg(
      func=velocity_mdp.self_collision_cost,
      weight=-1.0,
      params={"sensor_name": "self_collision", "force_threshold": 10.0},
    ),
  }


def _terminations(scene: stages.SceneParams) -> dict[str, TerminationTermCfg]:
  return {
    "time_out": TerminationTermCfg(func=envs_mdp.time_out, time_out=True),
    # Success ends the episode, but PPO bootstraps it like a time-out: as a true
    # terminal it would forfeit every later reward, and finishing (a one-off 50 x dt
    # = 1.0) would be worth less than the ~15 a robot earns by stalling beside the
    # ball. Evaluation reads the term itself, so it still counts as a success.
    "success": TerminationTermCfg(func=terminations.ball_at_target, time_out=True),
    "fall": TerminationTermCfg(
      func=terminations.robot_fell,
      params={"min_height": stages.FALL_HEIGHT, "max_tilt": stages.FALL_TILT_RAD},
    ),
    "ball_lost": TerminationTermCfg(
      func=terminations.ball_lost, params={"max_distance": scene.ball_lost_distance}
    ),
  }


def _metrics() -> dict[str, MetricsTermCfg]:
  return {
    "robot_obstacle_contact": MetricsTermCfg(func=metrics.robot_obstacle_contact),
    # The share of episodes in which the robot touched the obstacle at all (the
    # paper's contact figure is per trial); the line above is per step.
    "robot_obstacle_touched": MetricsTermCfg(
      func=metrics.robot_obstacle_contact, reduce="max"
    ),
    "ball_obstacle_contact": MetricsTermCfg(func=metrics.ball_obstacle_contact),
    "ball_obstacle_clearance": MetricsTermCfg(
      func=metrics.finite_clearance, reduce="max"
    ),
    "blocked": MetricsTermCfg(func=metrics.blocked),
    "ball_in_view": MetricsTermCfg(func=metrics.ball_in_view),
    "robot_ball_distance": MetricsTermCfg(func=metrics.robot_ball_distance),
    "ball_progress": MetricsTermCfg(func=metrics.ball_progress, reduce="sum"),
  }


def make_dribble_env_cfg(
  scene: stages.SceneParams,
  vision: bool = False,
  play: bool = False,
  head_mode: actions.HeadMode | None = None,
  video: bool = False,
  privileged_errors: PrivilegedErrors | None = None,
) -> ManagerBasedRlEnvCfg:
  """Build the dribbling env for one row of :mod:`stages` (a stage or a condition).

  ``vision`` adds the head depth camera and the ``depth``, ``head`` and
  ``ball_visible`` observation groups. ``head_mode`` defaults to ``estimate`` with
  vision (the deployable policy aims the head from its own ball estimate) and to
  ``track_ball`` without (phase 1 uses no image). ``play`` removes observation noise
  (for viewing and evaluation). ``video`` adds a third-person RGB camera that
  follows the robot (and the head depth camera). ``privileged_errors`` gives the
  actor's privileged inputs errors of the visual module's kind (the robust
  fine-tune); ``play`` shows the truth instead.
  """
  if head_mode is None:
    head_mode = "estimate" if vision else "track_ball"
  # Everything physical is in geom group 0; primitives render fast. mjlab needs
  # the same render settings on every camera of a scene. Videos draw the ground's
  # checker texture: on a uniform ground a camera that follows the robot shows no
  # motion at all (depth ignores textures).
  render = dict(enabled_geom_groups=(0,), use_shadows=False, use_textures=video)
  sensors: tuple = _contact_sensors()
  if vision or video:
    sensors += (
      HeadDepthCameraCfg(
        name=DEPTH_SENSOR,
        camera_name=geometry.CAMERA_MODEL_NAME,
        width=t1.DEPTH_WIDTH,
        height=t1.DEPTH_HEIGHT,
        data_types=("depth",),
        **render,
      ),
    )
  if video:
    sensors += (
      CameraSensorCfg(
        name=CHASE_SENSOR,
        camera_name=f"robot/{t1.CHASE_CAMERA}",
        width=VIDEO_WIDTH,
        height=VIDEO_HEIGHT,
        data_types=("rgb",),
        **render,
      ),
    )
  cfg = ManagerBasedRlEnvCfg(
    scene=SceneCfg(
      terrain=TerrainEntityCfg(
        terrain_type="plane", textures=(GRASS_CHECKER,), materials=(GRASS,)
      ),
      entities={
        "robot": t1.get_t1_robot_cfg(),
        "ball": get_ball_cfg(),
        "obstacle": get_obstacle_cfg(),
      },
      sensors=sensors,
      num_envs=1,
      extent=2.0,
    ),
    observations=_observations(vision, None if play else privileged_errors),
    actions={
      "joint_pos": JointPositionActionCfg(
        entity_name="robot",
        actuator_names=tuple(f"^{j}$" for j in t1.BODY_JOINTS),
        scale=t1.ACTION_SCALE_RAD,
        use_default_offset=True,
      ),
      "head": actions.HeadControllerCfg(mode=head_mode),
    },
    commands={
      "target": commands.TargetCommandCfg(scene=scene, debug_vis=True),
      "gait": commands.GaitCommandCfg(),
    },
    events={
      "reset_robot_joints": EventTermCfg(
        func=velocity_mdp.reset_joints_by_offset,
        mode="reset",
        params={
          "position_range": (0.0, 0.0),
          "velocity_range": (0.0, 0.0),
          "asset_cfg": SceneEntityCfg("robot", joint_names=(".*",)),
        },
      ),
      "chase_ball": EventTermCfg(func=events.chase_ball, mode="step"),
    },
    rewards=_rewards(),
    terminations=_terminations(scene),
    metrics=_metrics(),
    viewer=ViewerConfig(
      origin_type=ViewerConfig.OriginType.ASSET_BODY,
      entity_name="robot",
      body_name=t1.TRUNK_BODY,
      distance=4.0,
      elevation=-25.0,
      azimuth=135.0,
    ),
    sim=SimulationCfg(
      nconmax=60,
      njmax=400,
      mujoco=MujocoCfg(timestep=PHYSICS_DT_S, iterations=10, ls_iterations=20),
    ),
    decimation=round(CONTROL_DT_S / PHYSICS_DT_S),
    episode_length_s=stages.EPISODE_LENGTH_S,
  )
  if play:
    for group in ("actor", HEAD_GROUP):
      if group in cfg.observations:
        cfg.observations[group].enable_corruption = False
  return cfg


WALK_SPEED_MAX = 0.6
"""Largest commanded forward walking speed (m/s): above the 0.5-0.8 m/s ball speeds
of the dribbling commands' lower half, so stage 0 starts from a gait that keeps up."""
WALK_BACKWARD_MAX = 0.3
WALK_LATERAL_MAX = 0.25
"""Backward and sideways speeds are smaller: a dribbler mostly walks forward and
turns, and each extra direction costs samples this CPU does not have."""
WALK_WORLD_SHARE = 0.25
"""Share of envs whose command is fixed in the world (the robot has to turn to it);
the rest hold it in the heading frame, which teaches forward walking directly."""
WALK_INIT_VELOCITY_PROB = 0.3
"""Share of episodes that start already moving at the command (mjlab's option): a
robot pushed forward has to step forward to stay up, which a stepping-in-place
gait does not find by its own exploration."""
WALK_TRACKING_STD = 0.3
"""Width of the velocity-tracking kernel exp(-err^2 / std^2), m/s. mjlab's 0.5 pays
a robot marking time 70% of the full reward at a 0.3 m/s command (exp(-0.36)); at
0.3 it pays 37%, and walking is what earns the rest."""
WALK_TRACKING_WEIGHT = 4.0
"""Above the gait terms' 3 and 2: following the command must pay more than the
gait alone, or marking time is the optimum (as the run up to iteration 825 found)."""
BALL_TERMS = (
  "ball_velocity_tracking",
  "ball_speed_tracking",
  "ball_heading_tracking",
  "robot_ball_distance",
  "robot_ball_yaw",
  "ball_target_progress",
  "ball_target_reached",
  "nonfoot_ball_contact",
  "robot_obstacle_collision",
  "ball_obstacle_collision",
)
"""Reward terms that need a ball or an obstacle: the walking task drops them."""
BALL_METRICS = ("robot_ball_distance", "ball_progress")
"""Training metrics of the ball: the walking task, whose ball is parked, drops them."""


def make_walk_env_cfg(play: bool = False, video: bool = False) -> ManagerBasedRlEnvCfg:
  """The walking stage before stage 0: stage 0's robot, actor layout and gait,
  posture and regularisation terms, with a base-velocity command in place of the
  ball command and no ball to play.

  The command is a planar velocity held for a few seconds (mjlab's velocity
  command), mostly forward, observed in the heading frame in the slot where stage 0
  observes the commanded ball velocity. Most envs hold it in the heading frame (walk
  forward at this speed); a quarter hold it fixed in the world, so the robot has to
  turn to it, as it turns toward a ball. mjlab's velocity-tracking term pays for
  following it and ``face_command_direction`` for facing it.
  The privileged inputs read zero (no ball, no obstacle), so the weights of this
  task initialise stage 0 directly. ``video`` adds the chase camera.
  """
  cfg = make_dribble_env_cfg(
    stages.WALK_SCENE, play=play, head_mode="fixed", video=video
  )
  cfg.commands["walk"] = velocity_mdp.UniformVelocityCommandCfg(
    entity_name="robot",
    resampling_time_range=(4.0, 8.0),
    rel_standing_envs=0.1,
    rel_world_envs=WALK_WORLD_SHARE,
    init_velocity_prob=WALK_INIT_VELOCITY_PROB,
    heading_command=False,
    ranges=velocity_mdp.UniformVelocityCommandCfg.Ranges(
      lin_vel_x=(-WALK_BACKWARD_MAX, WALK_SPEED_MAX),
      lin_vel_y=(-WALK_LATERAL_MAX, WALK_LATERAL_MAX),
      ang_vel_z=(0.0, 0.0),
    ),
  )
  for group in ("actor", "critic"):
    cfg.observations[group].terms["ball_velocity_command"] = ObservationTermCfg(
      func=observations.command_xy, params={"command_name": "walk"}
    )
  for group in ("privileged", "critic"):
    terms = cfg.observations[group].terms
    for name, dim in (
      ("ball_pos", 3),
      ("ball_vel", 3),
      ("obstacle_pos", 2),
      ("obstacle_vel", 2),
      ("obstacle_present", 1),
    ):
      terms[name] = ObservationTermCfg(func=observations.absent, params={"dim": dim})
  cfg.observations["critic"].terms["target_pos"] = ObservationTermCfg(
    func=observations.absent, params={"dim": 2}
  )
  for name in BALL_TERMS:
    del cfg.rewards[name]
  cfg.rewards["track_linear_velocity"] = RewardTermCfg(
    func=velocity_mdp.track_linear_velocity,
    weight=WALK_TRACKING_WEIGHT,
    params={"std": WALK_TRACKING_STD, "command_name": "walk"},
  )
  cfg.rewards["face_command_direction"] = RewardTermCfg(
    func=rewards.face_command_direction,
    weight=2.0,
    params={"std": 0.6, "command_name": "walk"},
  )
  del cfg.terminations["success"]
  del cfg.terminations["ball_lost"]
  for name in BALL_METRICS:
    del cfg.metrics[name]
  for name, func in (
    ("velocity_error", metrics.velocity_tracking_error),
    ("commanded_speed", metrics.commanded_speed),
  ):
    cfg.metrics[name] = MetricsTermCfg(func=func, params={"command_name": "walk"})
  return cfg
