"""The head controller: an action term that takes no policy input.

The paper's policy acts on the 21 body joints; "the head is controlled
independently". This term points the head camera at the ball each policy step,
within the head joints' ranges and a rate limit, or holds a fixed pose.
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

  @property
  def action_dim(self) -> int:
    return 0

  @property
  def raw_action(self) -> torch.Tensor:
    return self._empty

  def desired_angles(self) -> torch.Tensor:
    """[B, 2] (yaw, pitch) that point the head's x axis at the ball."""
    data = self._entity.data
    pivot = data.body_link_pos_w[:, self._pivot_body]
    rel_b = quat_apply_inverse(
      data.root_link_quat_w, geometry.ball(self._env).data.root_link_pos_w - pivot
    )
    yaw = torch.atan2(rel_b[:, 1], rel_b[:, 0])
    # Positive head pitch turns the camera down.
    pitch = torch.atan2(-rel_b[:, 2], torch.norm(rel_b[:, :2], dim=-1))
    return torch.stack([yaw, pitch], dim=-1)

  def process_actions(self, actions: torch.Tensor) -> None:
    del actions  # The head takes no policy input.
    if self.cfg.mode == "fixed":
      goal = self._fixed.expand(self.num_envs, 2)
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


@dataclass(kw_only=True)
class HeadControllerCfg(ActionTermCfg):
  entity_name: str = "robot"
  mode: Literal["track_ball", "fixed"] = "track_ball"
  """``track_ball`` aims the camera at the ball; ``fixed`` holds ``fixed_pitch``."""
  max_rate: float = 4.0
  """Head joint speed limit in rad/s (well within what 7 N m moves a 0.6 kg head)."""
  fixed_pitch: float = math.radians(30.0)
  """Pitch held in ``fixed`` mode and at every reset: 30 deg down."""

  def build(self, env: ManagerBasedRlEnv) -> HeadController:
    return HeadController(self, env)
