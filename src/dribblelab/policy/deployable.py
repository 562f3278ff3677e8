"""The deployable policy: the visual module feeding the frozen phase-1 actor.

Its forward takes proprioception, the head's joint angles, the depth frame and the
recurrent state, and nothing else: no privileged quantity can reach it. Besides
the action it returns the module's scene estimates, from which the robot aims its
head (``ball_pos`` while ``ball_visible`` is above 0.5, a search sweep otherwise).
Its latent is the module's own, or (latent source ``encoder``) the phase-1 encoder's
on those estimates: the encoder then reads the module's outputs, never the truth.
"""

from __future__ import annotations

import copy

import torch
import torch.nn as nn

from dribblelab.policy.command_bend import bent_proprio
from dribblelab.policy.visual import (
  VisualAdaptationModule,
  privileged_estimate,
  require_latent_source,
)
from dribblelab.spec import LatentSource


class DeployablePolicy(nn.Module):
  """forward(proprio [B, 73], head_joint_pos [B, 2], depth [B, 1, 108, 192],
  hidden [B, 256]) -> (action [B, 21], hidden [B, 256], ball_pos [B, 3],
  ball_vel [B, 3], obstacle_pos [B, 2], obstacle_vel [B, 2], ball_visible [B, 1],
  obstacle_present [B, 1]); the last two are probabilities."""

  def __init__(
    self,
    visual: VisualAdaptationModule,
    actor: nn.Module,
    latent_source: LatentSource = "module",
  ) -> None:
    super().__init__()
    require_latent_source(latent_source)
    self.visual = copy.deepcopy(visual)
    # Only what maps [proprio, z] to the action: the normaliser and the MLP, and
    # the encoder where it maps the module's estimate to z. The privileged inputs
    # themselves never reach the graph.
    self.obs_normalizer = copy.deepcopy(actor.obs_normalizer)
    self.mlp = copy.deepcopy(actor.mlp)
    self.encoder = copy.deepcopy(actor.encoder) if latent_source == "encoder" else None
    # Plain floats: the bend, if the actor has one, is fixed in the exported graph.
    self.command_bend = actor.command_bend
    self.eval()

  def forward(
    self,
    proprio: torch.Tensor,
    head_joint_pos: torch.Tensor,
    depth: torch.Tensor,
    hidden: torch.Tensor,
  ) -> tuple[torch.Tensor, ...]:
    # The module reads the raw proprioception where it reads ego motion (its own
    # normaliser inside), as evaluation gives it.
    out = self.visual.step(depth, head_joint_pos, hidden, proprio)
    estimate = privileged_estimate(out)
    # The depth-only latent of policy.visual.acting_estimate, in one graph.
    z = out.z if self.encoder is None else self.encoder(estimate)
    clearance, near = self.command_bend
    if clearance > 0.0:
      proprio = bent_proprio(proprio, estimate, clearance, near)
    action = self.mlp(torch.cat([self.obs_normalizer(proprio), z], dim=-1))
    aux = out.aux
    return (
      action,
      out.hidden,
      aux["ball_pos"],
      aux["ball_vel"],
      aux["obstacle_pos"],
      aux["obstacle_vel"],
      torch.sigmoid(out.ball_visible),
      torch.sigmoid(out.obstacle_present),
    )
