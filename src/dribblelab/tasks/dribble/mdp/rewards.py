"""Reward terms of the paper's table that mjlab does not already provide.

The paper gives names and weights but no formulas; each docstring states the
standard form chosen. Weights live in one table in ``env_cfg.py``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from mjlab.managers.reward_manager import RewardTermCfg
from mjlab.managers.scene_entity_config import SceneEntityCfg
from mjlab.sensor import ContactSensor
from mjlab.utils.lab_api.math import wrap_to_pi

from dribblelab.policy.command_bend import robot_way_blocked, robot_way_to_ball
from dribblelab.spec import is_blocked
from dribblelab.tasks.dribble.mdp import geometry
from dribblelab.tasks.dribble.stages import SUCCESS_RADIUS

if TYPE_CHECKING:
  from mjlab.envs.manager_based_rl_env import ManagerBasedRlEnv

  from dribblelab.tasks.dribble.mdp.commands import GaitCommand

MOVING_BALL_SPEED = 0.1
"""Below this speed (m/s) the ball's heading is undefined and not rewarded."""


def _ball_vel_xy(env: ManagerBasedRlEnv) -> torch.Tensor:
  return geometry.ball(env).data.root_link_lin_vel_w[:, :2]


def _contact(env: ManagerBasedRlEnv, sensor_name: str) -> torch.Tensor:
  sensor: ContactSensor = env.scene[sensor_name]
  assert sensor.data.found is not None
  return sensor.data.found > 0  # [B, N]


def ball_velocity_tracking(
  env: ManagerBasedRlEnv,
  std: float,
  detour_clearance: float = 0.0,
  detour_near: float = 0.0,
) -> torch.Tensor:
  """exp(-|v_ball - v_cmd|^2 / std^2), planar, world frame. With
  ``detour_clearance`` > 0 (an avoidance variant, not the paper) v_cmd is bent
  around a blocking obstacle (:func:`geometry.reward_ball_cmd_w`)."""
  error = _ball_vel_xy(env) - geometry.reward_ball_cmd_w(
    env, detour_clearance, detour_near
  )
  return torch.exp(-torch.sum(error**2, dim=-1) / std**2)


def ball_speed_tracking(env: ManagerBasedRlEnv, std: float) -> torch.Tensor:
  """exp(-(|v_ball| - |v_cmd|)^2 / std^2)."""
  speed = torch.norm(_ball_vel_xy(env), dim=-1)
  speed_cmd = torch.norm(geometry.target_term(env).ball_cmd_w, dim=-1)
  return torch.exp(-((speed - speed_cmd) ** 2) / std**2)


def ball_heading_tracking(
  env: ManagerBasedRlEnv,
  std: float,
  detour_clearance: float = 0.0,
  detour_near: float = 0.0,
) -> torch.Tensor:
  """exp(-angle(v_ball, v_cmd)^2 / std^2) while the ball moves and a command is
  active, else 0. ``detour_clearance`` as in :func:`ball_velocity_tracking`."""
  vel = _ball_vel_xy(env)
  cmd = geometry.reward_ball_cmd_w(env, detour_clearance, detour_near)
  angle = wrap_to_pi(
    torch.atan2(vel[:, 1], vel[:, 0]) - torch.atan2(cmd[:, 1], cmd[:, 0])
  )
  moving = (torch.norm(vel, dim=-1) > MOVING_BALL_SPEED) & (torch.norm(cmd, dim=-1) > 0)
  return torch.exp(-(angle**2) / std**2) * moving.float()


def _ball_from_robot_yaw(env: ManagerBasedRlEnv) -> torch.Tensor:
  """The ball relative to the robot, planar, in the robot's heading frame [B, 2]."""
  return geometry.to_yaw_frame(
    env,
    geometry.ball(env).data.root_link_pos_w[:, :2]
    - geometry.robot(env).data.root_link_pos_w[:, :2],
  )


def _facing(direction: torch.Tensor, std: float) -> torch.Tensor:
  """exp(-yaw_error^2 / std^2) of the robot's heading against ``direction`` [B, 2]
  (heading frame)."""
  yaw_error = torch.atan2(direction[:, 1], direction[:, 0])
  return torch.exp(-(yaw_error**2) / std**2)


def robot_ball_yaw(
  env: ManagerBasedRlEnv, std: float, detour_clearance: float = 0.0
) -> torch.Tensor:
  """exp(-yaw_error^2 / std^2): the robot faces the ball. With
  ``detour_clearance`` > 0 (the ``around`` avoidance variant, not the paper's),
  while the obstacle blocks the robot's own straight way to the ball it faces a
  waypoint that far beside the obstacle instead
  (:func:`policy.command_bend.robot_way_to_ball`)."""
  to_ball = _ball_from_robot_yaw(env)
  if detour_clearance > 0.0:
    to_ball = robot_way_to_ball(
      to_ball,
      geometry.obstacle_pos_yaw(env),
      geometry.target_term(env).obstacle_present,
      detour_clearance,
    )
  return _facing(to_ball, std)


def robot_way_round(
  env: ManagerBasedRlEnv, clearance: float, std: float
) -> torch.Tensor:
  """In [0, 1]: while the obstacle blocks the robot's own straight way to the ball
  (:func:`policy.command_bend.robot_way_blocked`), exp(-yaw_error^2 / std^2) of the
  robot's heading against the waypoint ``clearance`` beside the obstacle
  (:func:`policy.command_bend.robot_way_to_ball`); 0 on every other step.

  An avoidance variant (``around-strong``), not the paper's. ``around`` bends the
  paper's yaw term on those steps, which changed its pay by about 1.4 per 30 s of
  static scenes against returns of about 100 (issue 25, session 22); this term is
  paid on those steps alone, at a weight of its own."""
  to_ball = _ball_from_robot_yaw(env)
  obstacle = geometry.obstacle_pos_yaw(env)
  present = geometry.target_term(env).obstacle_present
  way = robot_way_to_ball(to_ball, obstacle, present, clearance)
  blocked = robot_way_blocked(to_ball, obstacle, present)
  return _facing(way, std) * blocked.float()


class _DistanceProgress:
  """How fast a distance shrinks, (previous - current) / dt in m/s (negative while
  it grows). The first step of an episode earns nothing: the distance then jumps
  from the last episode's scene to the new one."""

  def __init__(self, cfg: RewardTermCfg, env: ManagerBasedRlEnv):
    del cfg
    self._previous = torch.zeros(env.num_envs, device=env.device)
    self._fresh = torch.ones(env.num_envs, dtype=torch.bool, device=env.device)

  def _progress(self, env: ManagerBasedRlEnv, distance: torch.Tensor) -> torch.Tensor:
    """Closing speed [B] of ``distance`` [B] since the last step."""
    previous = torch.where(self._fresh, distance, self._previous)
    progress = (previous - distance) / env.step_dt
    self._previous = distance
    self._fresh[:] = False
    return progress

  def reset(self, env_ids: torch.Tensor | slice | None = None) -> None:
    self._fresh[env_ids if env_ids is not None else slice(None)] = True


class ball_target_progress(_DistanceProgress):
  """Ball-target distance closed since the last step, in m/s."""

  def __call__(self, env: ManagerBasedRlEnv) -> torch.Tensor:
    return self._progress(env, geometry.ball_target_distance(env))


class robot_ball_distance(_DistanceProgress):
  """Potential-based pull toward the ball: (phi(s') - phi(s)) / dt with
  phi = -scale * max(d - reach, 0) of the planar robot-ball distance d.

  Why this form: mjlab multiplies every term by dt (0.02 s) and the paper's weight
  is 0.05, so the per-step reward is 0.05 * (phi(s') - phi(s)), 0.05 * scale per
  metre approached. The former exp(-d) gave a standing robot 1 to 3 m away at most
  0.05 * 0.02 * exp(-1) = 4e-4 per step more per metre closer, far below the
  0.02 per step that exploration noise costs in action rate (std 0.5 on 21 joints:
  0.1 * 0.02 * 21 * 2 * 0.25). With scale 50, walking at 0.4 m/s toward the ball
  pays 0.05 * 50 * 0.4 * 0.02 = 0.02 per step at any distance beyond ``reach``,
  and each metre approached is worth 2.5, the order of ball_target_progress's 2.0
  per metre of ball toward the target. Standing still earns nothing, and the sum
  over an episode telescopes to phi(end) - phi(start), so the term guides the
  approach without paying for any place. Within ``reach`` (dribbling distance)
  phi is flat: a ball at the feet is not pulled on further.
  """

  def __call__(
    self, env: ManagerBasedRlEnv, scale: float, reach: float
  ) -> torch.Tensor:
    beyond = (geometry.robot_ball_distance_xy(env) - reach).clamp(min=0.0)  # [B]
    return scale * self._progress(env, beyond)


def face_command_direction(
  env: ManagerBasedRlEnv, command_name: str, std: float
) -> torch.Tensor:
  """exp(-angle^2 / std^2) of the commanded velocity's bearing in the heading frame:
  the robot turns to walk forward, as it must turn to face a ball. A standing
  command (speed under MOVING_BALL_SPEED) pays 1 for any heading."""
  command = env.command_manager.get_command(command_name)[:, :2]
  facing = _facing(command, std)
  moving = torch.norm(command, dim=-1) > MOVING_BALL_SPEED
  return torch.where(moving, facing, torch.ones_like(facing))


def _gait(env: ManagerBasedRlEnv, command_name: str) -> GaitCommand:
  return env.command_manager.get_term(command_name)  # type: ignore[return-value]


def swing_phase(
  env: ManagerBasedRlEnv,
  command_name: str,
  swing_height: float,
  std: float,
  asset_cfg: SceneEntityCfg,
) -> torch.Tensor:
  """Sum over the feet the gait clock says should swing of
  exp(-(h - h_ref)^2 / std^2), with h the sole's height and h_ref the clock's arc,
  ``swing_height`` x sin(pi x the swing's progress).

  It pays for lifting the right foot at the right time, and from the first
  millimetre: a count of feet in the air (the first form used here) pays nothing
  until a foot leaves the ground, and three CPU runs (two of stage 0, one of the
  walking stage) learned to stand still beside it, stance reward full and swing
  reward near zero. A foot left on the ground still earns exp(-(0.08 / 0.05)^2) =
  0.08 at mid-swing, and more near the ends of the arc, so the slope toward
  lifting it is there from the start.
  """
  gait = _gait(env, command_name)
  height = geometry.robot(env).data.site_pos_w[:, asset_cfg.site_ids, 2]  # [B, 2]
  target = swing_height * gait.swing_arc()  # [B, 2]
  match = torch.exp(-((height - target) ** 2) / std**2)
  return torch.sum(gait.swing_mask() * match, dim=-1)


def stance_phase(
  env: ManagerBasedRlEnv, sensor_name: str, command_name: str
) -> torch.Tensor:
  """Number of feet on the ground while the gait clock says they should stand."""
  on_ground = _contact(env, sensor_name).float()
  return torch.sum((1.0 - _gait(env, command_name).swing_mask()) * on_ground, dim=-1)


def feet_distance(
  env: ManagerBasedRlEnv,
  min_distance: float,
  max_distance: float,
  asset_cfg: SceneEntityCfg,
) -> torch.Tensor:
  """How far the feet's lateral spacing (heading frame) leaves [min, max], in m."""
  feet = geometry.robot(env).data.site_pos_w[:, asset_cfg.site_ids, :2]  # [B, 2, 2]
  lateral = geometry.to_yaw_frame(env, feet[:, 0] - feet[:, 1])[:, 1].abs()
  return (min_distance - lateral).clamp(min=0.0) + (lateral - max_distance).clamp(
    min=0.0
  )


def contact_indicator(env: ManagerBasedRlEnv, sensor_name: str) -> torch.Tensor:
  """1 while any primary of the contact sensor touches its secondary.

  Used for foot-foot contact, non-foot ball contact and both obstacle collisions.
  """
  return _contact(env, sensor_name).any(dim=-1).float()


def ball_target_reached(env: ManagerBasedRlEnv) -> torch.Tensor:
  """1 on the step the ball is within the success radius (the episode then ends)."""
  return (geometry.ball_target_distance(env) <= SUCCESS_RADIUS).float()


def foot_slip(
  env: ManagerBasedRlEnv, sensor_name: str, asset_cfg: SceneEntityCfg
) -> torch.Tensor:
  """Sum over feet in contact of the squared planar foot speed."""
  in_contact = _contact(env, sensor_name).float()
  foot_vel = geometry.robot(env).data.site_lin_vel_w[:, asset_cfg.site_ids, :2]
  return torch.sum(torch.sum(foot_vel**2, dim=-1) * in_contact, dim=-1)


class foot_swing_height:
  """At each landing, (peak swing height / target - 1)^2, summed over feet.

  Flat ground: a foot's height is its sole site's z.
  """

  def __init__(self, cfg: RewardTermCfg, env: ManagerBasedRlEnv):
    del cfg
    self._peak = torch.zeros(env.num_envs, 2, device=env.device)

  def __call__(
    self,
    env: ManagerBasedRlEnv,
    sensor_name: str,
    target_height: float,
    asset_cfg: SceneEntityCfg,
  ) -> torch.Tensor:
    sensor: ContactSensor = env.scene[sensor_name]
    height = geometry.robot(env).data.site_pos_w[:, asset_cfg.site_ids, 2]  # [B, 2]
    in_air = ~_contact(env, sensor_name)
    self._peak = torch.where(in_air, torch.maximum(self._peak, height), self._peak)
    landed = sensor.compute_first_contact(dt=env.step_dt)
    cost = torch.sum(((self._peak / target_height - 1.0) ** 2) * landed.float(), dim=-1)
    self._peak = torch.where(landed, torch.zeros_like(self._peak), self._peak)
    return cost

  def reset(self, env_ids: torch.Tensor | slice | None = None) -> None:
    self._peak[env_ids if env_ids is not None else slice(None)] = 0.0


def obstacle_proximity(
  env: ManagerBasedRlEnv, subject: str, inner: float, outer: float
) -> torch.Tensor:
  """A dense cost in [0, 1] for ``subject``'s ("robot" or "ball") planar centre
  distance d to the obstacle's: 0 beyond ``outer``, rising linearly to 1 at
  ``inner`` (about touching) and held there; 0 while no obstacle is present.

  An avoidance variant, not the paper's (which pays obstacles on contact only):
  a contact indicator gives no slope before the touch, so nothing tells a policy
  that passing wider is better until it is too late to steer."""
  term = geometry.target_term(env)
  entity = geometry.robot(env) if subject == "robot" else geometry.ball(env)
  distance = torch.norm(entity.data.root_link_pos_w[:, :2] - term.obstacle_xy_w, dim=-1)
  ramp = ((outer - distance) / (outer - inner)).clamp(min=0.0, max=1.0)
  return ramp * term.obstacle_present.float()


def ball_toward_obstacle(env: ManagerBasedRlEnv) -> torch.Tensor:
  """A cost in [0, 1] for the ball rolling at an obstacle that blocks its way: the
  squared cosine of the angle between the ball's planar velocity and the direction
  from the ball to the obstacle where that cosine is positive; 0 while the obstacle
  does not block (:func:`dribblelab.spec.is_blocked`: ahead on the way to the
  target, within 2 m and 0.75 m of the line) or the ball is slower than
  ``MOVING_BALL_SPEED``.

  An avoidance variant, not the paper's. The proximity costs pay for where the
  ball is; this pays for where it is going, from 2 m out, while turning it aside
  still costs little."""
  term = geometry.target_term(env)
  ball_xy = geometry.ball(env).data.root_link_pos_w[:, :2]
  velocity = _ball_vel_xy(env)
  to_obstacle = term.obstacle_xy_w - ball_xy
  speed = torch.norm(velocity, dim=-1)
  cosine = torch.sum(velocity * to_obstacle, dim=-1) / (
    speed * torch.norm(to_obstacle, dim=-1)
  ).clamp(min=1e-6)
  blocked = is_blocked(
    ball_xy, term.target_w, term.obstacle_xy_w, term.obstacle_present
  )
  return (
    cosine.clamp(min=0.0).square() * (blocked & (speed > MOVING_BALL_SPEED)).float()
  )
