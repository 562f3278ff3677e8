"""The head controller: an action term that takes no policy input.

The paper's policy acts on the 21 body joints; "the head is controlled
independently". This term points the head camera each policy step, within the head
joints' ranges and a rate limit: at the true ball (``track_ball``, phase 1 only,
where no image is used), at a ball estimate that the deployable policy supplies
(``estimate``, sweeping in search of the ball while the policy does not see it), or
at a fixed pose (``fixed``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import torch
from mjlab.managers.action_manager import ActionTerm, ActionTermCfg
from mjlab.utils.lab_api.math import quat_apply_inverse

from dribblelab.robots import t1
from dribblelab.tasks.dribble.mdp import geometry

if TYPE_CHECKING:
  from mjlab.envs.manager_based_rl_env import ManagerBasedRlEnv

HeadMode = Literal["track_ball", "estimate", "fixed", "commanded"]


class HeadController(ActionTerm):
  cfg: HeadControllerCfg

  def __init__(self, cfg: HeadControllerCfg, env: ManagerBasedRlEnv):
    super().__init__(cfg, env)
    ids, _ = self._entity.find_joints(t1.HEAD_JOINTS, preserve_order=True)
    self._joint_ids = torch.tensor(ids, device=self.device)
    limits = self._entity.data.soft_joint_pos_limits[0, self._joint_ids]  # [2, 2]
    self._low, self._high = limits[:, 0], limits[:, 1]
    self._pivot_body = self._entity.find_bodies(("H1",))[0][0]
    self._fixed = torch.tensor([0.0, cfg.fixed_pitch], device=self.device)
    self._target = self._fixed.repeat(self.num_envs, 1)
    self._empty = torch.zeros(self.num_envs, 0, device=self.device)
    self._estimate_b = torch.zeros(self.num_envs, 3, device=self.device)
    self._visible = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
    self._search_phase = torch.zeros(self.num_envs, device=self.device)
    self._commanded = self._fixed.repeat(self.num_envs, 1)
    self.aim_pitch_offset = 0.0
    """How far above the ball estimate (rad) ``estimate`` mode aims the camera: a
    deployable policy's own setting (:meth:`set_aim_pitch_offset`); 0 puts the ball
    in the image's centre."""

  @property
  def action_dim(self) -> int:
    return 0

  @property
  def raw_action(self) -> torch.Tensor:
    return self._empty

  @property
  def target(self) -> torch.Tensor:
    """[B, 2] the (yaw, pitch) joint targets the head is driven to."""
    return self._target

  def set_ball_estimate(self, ball_pos_b: torch.Tensor, visible: torch.Tensor) -> None:
    """What ``estimate`` mode aims at from the next step on: the ball [B, 3] in the
    trunk frame (as the privileged ``ball_pos``), trusted where ``visible`` [B]."""
    self._estimate_b = ball_pos_b.detach().to(self.device)
    self._visible = visible.to(device=self.device, dtype=torch.bool)

  def set_aim_pitch_offset(self, radians: float) -> None:
    """Aim ``estimate`` mode this far above the ball estimate from the next step on
    (positive: the camera looks further ahead, the ball lower in the image)."""
    self.aim_pitch_offset = float(radians)

  def set_commanded(self, target: torch.Tensor) -> None:
    """What ``commanded`` mode drives the head to from the next step on: (yaw,
    pitch) [B, 2] from outside, e.g. a robot runtime running its own head law."""
    self._commanded = target.detach().to(self.device)

  def desired_angles(self) -> torch.Tensor:
    """[B, 2] (yaw, pitch) that point the head's x axis at the true ball."""
    return self._aim(geometry.ball_pos_b(self._env))

  def _aim(self, ball_pos_b: torch.Tensor) -> torch.Tensor:
    """[B, 2] (yaw, pitch) that point the head at a trunk-frame point [B, 3]."""
    data = self._entity.data
    pivot_b = quat_apply_inverse(
      data.root_link_quat_w,
      data.body_link_pos_w[:, self._pivot_body] - data.root_link_pos_w,
    )
    rel_b = ball_pos_b - pivot_b
    yaw = torch.atan2(rel_b[:, 1], rel_b[:, 0])
    # Positive head pitch turns the camera down.
    pitch = torch.atan2(-rel_b[:, 2], torch.norm(rel_b[:, :2], dim=-1))
    return torch.stack([yaw, pitch], dim=-1)

  def _search(self) -> torch.Tensor:
    """[B, 2] the sweep while the ball is not seen: yaw swings side to side at the
    search pitch; its clock runs only while searching."""
    searching = (~self._visible).float()
    self._search_phase += searching * self._env.step_dt / self.cfg.search_period_s
    yaw = self.cfg.search_yaw_amplitude * torch.sin(2.0 * math.pi * self._search_phase)
    return torch.stack([yaw, torch.full_like(yaw, self.cfg.search_pitch)], dim=-1)

  def _estimate_goal(self) -> torch.Tensor:
    """[B, 2] aim at the supplied estimate where it is trusted, else search."""
    search = self._search()
    aim = self._aim(self._estimate_b)
    # Positive pitch turns the camera down, so aiming above the ball subtracts.
    aim[:, 1] -= self.aim_pitch_offset
    return torch.where(self._visible[:, None], aim, search)

  def process_actions(self, actions: torch.Tensor) -> None:
    del actions  # The head takes no policy input.
    if self.cfg.mode == "fixed":
      goal = self._fixed.expand(self.num_envs, 2)
    elif self.cfg.mode == "estimate":
      goal = self._estimate_goal()
    elif self.cfg.mode == "commanded":
      goal = self._commanded
    else:
      goal = self.desired_angles()
    max_step = self.cfg.max_rate * self._env.step_dt
    step = (goal - self._target).clamp(-max_step, max_step)
    self._target = torch.maximum(
      torch.minimum(self._target + step, self._high), self._low
    )

  def apply_actions(self) -> None:
    self._entity.set_joint_position_target(self._target, joint_ids=self._joint_ids)

  def reset(self, env_ids: torch.Tensor | slice | None = None) -> None:
    ids = env_ids if env_ids is not None else slice(None)
    self._target[ids] = self._fixed
    # A new episode starts searching: the last one's estimate says nothing of it.
    self._visible[ids] = False
    self._search_phase[ids] = 0.0


@dataclass(kw_only=True)
class HeadControllerCfg(ActionTermCfg):
  entity_name: str = "robot"
  mode: HeadMode = "track_ball"
  """``track_ball`` aims the camera at the true ball (phase 1: no image is used);
  ``estimate`` aims it at the estimate given to ``set_ball_estimate`` and searches
  while that is not trusted (the deployable policy); ``fixed`` holds
  ``fixed_pitch``; ``commanded`` follows the targets given to ``set_commanded``
  (a robot runtime's own head law, ``dribblelab.robot``)."""
  max_rate: float = 4.0
  """Head joint speed limit in rad/s (well within what 7 N m moves a 0.6 kg head)."""
  fixed_pitch: float = math.radians(30.0)
  """Pitch held in ``fixed`` mode and at every reset: 30 deg down."""
  search_pitch: float = math.radians(45.0)
  """Pitch of the search sweep: 45 deg down puts the ground from about 0.3 m to
  4 m ahead in the 58 deg vertical view, where a lost ball lies before the 2 m
  ball-lost limit."""
  search_yaw_amplitude: float = 1.2
  """Largest yaw of the search sweep (rad), inside the joint's +-1.57."""
  search_period_s: float = 3.0
  """One left-right sweep: a peak yaw rate of 2.5 rad/s, under ``max_rate``."""

  def build(self, env: ManagerBasedRlEnv) -> HeadController:
    return HeadController(self, env)
