"""Command terms: the persistent target (with the episode's scene) and the gait clock."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from mjlab.entity import Entity
from mjlab.managers.command_manager import CommandTerm, CommandTermCfg
from mjlab.utils.lab_api.math import quat_apply_inverse, quat_from_euler_xyz, yaw_quat

from dribblelab.robots.t1 import HOME_KEYFRAME
from dribblelab.scene.ball import BALL_RADIUS
from dribblelab.tasks.dribble.mdp.scene_sampler import SceneBatch, sample_scenes
from dribblelab.tasks.dribble.stages import SUCCESS_RADIUS, SceneParams

if TYPE_CHECKING:
  from mjlab.envs.manager_based_rl_env import ManagerBasedRlEnv
  from mjlab.viewer.debug_visualizer import DebugVisualizer

NEVER_S = 1.0e9
"""A resampling time no episode reaches: the target persists for the episode."""


class TargetCommand(CommandTerm):
  """The episode's target and scene.

  At reset it draws (or takes from :meth:`set_next_scenes`) the scene, places the
  robot, the ball and the obstacle, and holds the world-frame target ``target_w``
  ``[B, 2]`` for the whole episode. Its ``command`` is the commanded ball velocity
  in the robot's body (yaw) frame ``[B, 2]``: toward the target at the episode's
  commanded speed, and zero once the ball is within the success radius.
  """

  cfg: TargetCommandCfg

  def __init__(self, cfg: TargetCommandCfg, env: ManagerBasedRlEnv):
    super().__init__(cfg, env)
    self.robot: Entity = env.scene[cfg.robot_name]
    self.ball: Entity = env.scene[cfg.ball_name]
    self.obstacle: Entity = env.scene[cfg.obstacle_name]
    n, dev = self.num_envs, self.device
    self.target_w = torch.zeros(n, 2, device=dev)
    self.obstacle_xy_w = torch.zeros(n, 2, device=dev)
    """Obstacle position in the world; the attacker event moves it."""
    self.obstacle_vel_w = torch.zeros(n, 2, device=dev)
    self.obstacle_mode = torch.zeros(n, dtype=torch.long, device=dev)
    self.attacker_speed = torch.zeros(n, device=dev)
    self.ball_speed_command = torch.zeros(n, device=dev)
    self.ball_cmd_w = torch.zeros(n, 2, device=dev)
    self.ball_cmd_b = torch.zeros(n, 2, device=dev)
    self._pending: dict[int, SceneBatch] = {}
    self.metrics["ball_target_distance"] = torch.zeros(n, device=dev)

  @property
  def command(self) -> torch.Tensor:
    return self.ball_cmd_b

  @property
  def obstacle_present(self) -> torch.Tensor:
    return self.obstacle_mode > 0

  def set_next_scenes(self, env_ids: torch.Tensor, scenes: SceneBatch) -> None:
    """Use these scenes (one row per env id) at those envs' next reset, instead of
    drawing. Evaluation uses this to give every policy the same trials."""
    for row, env_id in enumerate(env_ids.tolist()):
      self._pending[env_id] = scenes.select(slice(row, row + 1))

  def _update_metrics(self) -> None:
    ball_xy = self.ball.data.root_link_pos_w[:, :2]
    self.metrics["ball_target_distance"] = torch.norm(ball_xy - self.target_w, dim=-1)

  def _scenes_for(self, env_ids: torch.Tensor) -> SceneBatch:
    drawn = sample_scenes(self.cfg.scene, len(env_ids))
    rows = []
    for row, env_id in enumerate(env_ids.tolist()):
      pending = self._pending.pop(env_id, None)
      rows.append(pending if pending is not None else drawn.select(slice(row, row + 1)))
    return SceneBatch.cat(rows).to(self.device)

  def _resample_command(self, env_ids: torch.Tensor) -> None:
    scenes = self._scenes_for(env_ids)
    origin = self._env.scene.env_origins[env_ids, :2]
    self.target_w[env_ids] = origin + scenes.target_xy
    self.obstacle_xy_w[env_ids] = origin + scenes.obstacle_xy
    self.obstacle_vel_w[env_ids] = 0.0
    self.obstacle_mode[env_ids] = scenes.obstacle_mode
    self.attacker_speed[env_ids] = scenes.attacker_speed
    self.ball_speed_command[env_ids] = scenes.ball_speed_command
    self._place_entities(env_ids, scenes, origin)

  def _place_entities(
    self, env_ids: torch.Tensor, scenes: SceneBatch, origin: torch.Tensor
  ) -> None:
    n = len(env_ids)
    zeros = torch.zeros(n, device=self.device)
    robot_pose = torch.zeros(n, 7, device=self.device)
    robot_pose[:, :2] = origin + scenes.robot_xy
    robot_pose[:, 2] = HOME_KEYFRAME.pos[2]
    robot_pose[:, 3:] = quat_from_euler_xyz(zeros, zeros, scenes.robot_yaw)
    self.robot.write_root_link_pose_to_sim(robot_pose, env_ids=env_ids)
    self.robot.write_root_link_velocity_to_sim(
      torch.zeros(n, 6, device=self.device), env_ids
    )

    ball_pose = torch.zeros(n, 7, device=self.device)
    ball_pose[:, :2] = origin + scenes.ball_xy
    ball_pose[:, 2] = BALL_RADIUS
    ball_pose[:, 3] = 1.0
    self.ball.write_root_link_pose_to_sim(ball_pose, env_ids=env_ids)
    self.ball.write_root_link_velocity_to_sim(
      torch.zeros(n, 6, device=self.device), env_ids
    )
    write_obstacle_pose(self.obstacle, self.obstacle_xy_w[env_ids], env_ids)

  def _update_command(self, env_ids: torch.Tensor | None) -> None:
    del env_ids  # A pure function of the current state.
    to_target = self.target_w - self.ball.data.root_link_pos_w[:, :2]
    distance = torch.norm(to_target, dim=-1, keepdim=True)
    direction = to_target / distance.clamp(min=1e-6)
    active = (distance > SUCCESS_RADIUS).float()
    self.ball_cmd_w = direction * self.ball_speed_command[:, None] * active
    cmd_w3 = torch.cat([self.ball_cmd_w, torch.zeros_like(distance)], dim=-1)
    yaw_only = yaw_quat(self.robot.data.root_link_quat_w)
    self.ball_cmd_b = quat_apply_inverse(yaw_only, cmd_w3)[:, :2]

  def _debug_vis_impl(self, visualizer: DebugVisualizer) -> None:
    target = self.target_w.cpu().numpy()
    for i in visualizer.get_env_indices(self.num_envs):
      visualizer.add_sphere(
        center=np.array([target[i, 0], target[i, 1], 0.05]),
        radius=0.1,
        color=(0.1, 0.8, 0.2, 0.9),
        label=f"target_{i}",
      )


def write_obstacle_pose(
  obstacle: Entity, xy_w: torch.Tensor, env_ids: torch.Tensor
) -> None:
  pose = torch.zeros(len(env_ids), 7, device=xy_w.device)
  pose[:, :2] = xy_w
  pose[:, 3] = 1.0
  obstacle.write_mocap_pose_to_sim(pose, env_ids=env_ids)


@dataclass(kw_only=True)
class TargetCommandCfg(CommandTermCfg):
  scene: SceneParams
  """The stage's or condition's scene parameters."""
  robot_name: str = "robot"
  ball_name: str = "ball"
  obstacle_name: str = "obstacle"
  resampling_time_range: tuple[float, float] = (NEVER_S, NEVER_S)

  def build(self, env: ManagerBasedRlEnv) -> TargetCommand:
    return TargetCommand(self, env)


class GaitCommand(CommandTerm):
  """A gait clock: ``command`` is [sin(2 pi phase), cos(2 pi phase)].

  The left foot is meant to swing while sin > 0 and the right foot while sin < 0
  (:func:`swing_mask`); each episode starts at phase 0.
  """

  cfg: GaitCommandCfg

  def __init__(self, cfg: GaitCommandCfg, env: ManagerBasedRlEnv):
    super().__init__(cfg, env)
    self.phase = torch.zeros(self.num_envs, device=self.device)
    self._clock = torch.zeros(self.num_envs, 2, device=self.device)

  @property
  def command(self) -> torch.Tensor:
    return self._clock

  def _update_metrics(self) -> None:
    pass

  def _resample_command(self, env_ids: torch.Tensor) -> None:
    self.phase[env_ids] = 0.0

  def _update_command(self, env_ids: torch.Tensor | None) -> None:
    if env_ids is None:
      # Envs reset during this step (episode length 0) keep phase 0 for their
      # first observation, as after an explicit reset().
      running = (self._env.episode_length_buf > 0).float()
      advance = running * self._env.step_dt / self.cfg.period_s
      self.phase = torch.remainder(self.phase + advance, 1.0)
    angle = 2.0 * math.pi * self.phase
    self._clock = torch.stack([torch.sin(angle), torch.cos(angle)], dim=-1)

  def swing_arc(self) -> torch.Tensor:
    """[B, 2] (left, right): sin(pi x progress through the foot's swing), 0 while
    the foot stands; the swing of the left foot spans phase 0-0.5, the right's
    0.5-1, so this is |sin(2 pi phase)| on the swinging foot."""
    s = torch.sin(2.0 * math.pi * self.phase)
    return torch.stack([s.clamp(min=0.0), (-s).clamp(min=0.0)], dim=-1)

  def swing_mask(self) -> torch.Tensor:
    """[B, 2] (left, right): 1 where that foot should be in the air now."""
    s = torch.sin(2.0 * math.pi * self.phase)
    return torch.stack([s > 0, s < 0], dim=-1).float()


@dataclass(kw_only=True)
class GaitCommandCfg(CommandTermCfg):
  period_s: float = 0.7
  """Stride period: one left and one right swing. 0.7 s is about 1.4 steps/s per
  foot, a comfortable walking cadence for a robot of the T1's 1.2 m height."""
  resampling_time_range: tuple[float, float] = (NEVER_S, NEVER_S)

  def build(self, env: ManagerBasedRlEnv) -> GaitCommand:
    return GaitCommand(self, env)
