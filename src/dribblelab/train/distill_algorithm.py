"""Phase 2's update rule: the visual adaptation module learns to reproduce the
frozen actor's privileged latent.

L_adapt = ||z_adapt - z_priv||^2 + sum_k lambda_k ||aux_k - truth_k||^2
          + lambda_present BCE(present) + lambda_visible BCE(ball in view)

The module learns by truncated backpropagation through time over ``seq_len``
frames, from the GRU state the rollout had at the window's start. As in rsl_rl,
the algorithm acts on one frame and updates on a finished rollout; the runner
(:mod:`dribblelab.train.distill`) steps the env, keeps the rollout, logs and
saves.
"""

from __future__ import annotations

import torch
from torch.nn.functional import binary_cross_entropy_with_logits as bce

from dribblelab.configs import DistillConfig
from dribblelab.policy.visual import (
  VisualOutput,
  acting_estimate,
  estimate_with_ball,
  split_privileged,
)
from dribblelab.spec import BALL_POS, BALL_VEL
from dribblelab.tasks.dribble.env_cfg import HEAD_GROUP, VISIBILITY_GROUP
from dribblelab.train import data_parallel

Frames = dict[str, torch.Tensor]
"""A rollout's frames [T, B, ...] by name: ``depth``, ``head``, ``privileged``,
``visible`` (ball in view), ``proprio`` (the actor's proprioception; read only by a
module with ego motion), ``starts`` (an episode begins at this frame) and
``teacher`` (the teacher's latent drove this frame)."""


class LatentDistillation:
  """The loss on a window of frames and the optimizer step, for a frozen actor
  (its encoder gives the target z_priv) and the visual module being trained."""

  def __init__(
    self,
    cfg: DistillConfig,
    actor,
    visual,
    optimizer: torch.optim.Optimizer,
    seq_len: int,
    num_mini_batches: int = 1,
  ) -> None:
    self.cfg, self.actor, self.visual, self.optimizer = cfg, actor, visual, optimizer
    self.seq_len = seq_len
    """Frames per TBPTT window; the rollout's length is a multiple of it."""
    self.num_mini_batches = num_mini_batches
    """Groups the envs of each window are split into, one optimizer step each."""

  @torch.no_grad()
  def act(
    self, obs, hidden: torch.Tensor, use_teacher: torch.Tensor
  ) -> tuple[torch.Tensor, VisualOutput, tuple[torch.Tensor, torch.Tensor]]:
    """The actor's action on the student's latent, or on the teacher's where
    ``use_teacher`` [B, 1] holds; the student's output (its next GRU state and its
    estimates); and what the head aims at (the ball estimate [B, 3], trusted where
    [B]). With ``out_of_view = ground-truth`` the student acts as evaluation runs
    it: on frames where the ball is out of view its latent and the head's aim take
    the true ball position in place of its estimate."""
    # A module with ego motion learns its input's statistics from the rollouts, as
    # rsl_rl's actors do their observations' (each process from its own envs).
    self.visual.learn_ego_motion_statistics(obs["actor"])
    out = self.visual.step(obs["depth"], obs[HEAD_GROUP], hidden, obs["actor"])
    z_student, *aim = acting_estimate(
      out,
      self.cfg.out_of_view,
      obs["privileged"][:, BALL_POS],
      obs[VISIBILITY_GROUP][:, 0] > 0.5,
      self.actor.encode,
      self.cfg.latent_source,
    )
    truth = obs["privileged"]
    z = torch.where(use_teacher, self.actor.encode(truth), z_student)
    proprio = obs["actor"]
    if self.actor.bends:
      # Around what drives it: the truth for the teacher's rows, the student's
      # estimate (as evaluation gives it) for the others.
      belief = torch.where(use_teacher, truth, estimate_with_ball(out, aim[0]))
      proprio = self.actor.told_proprio(proprio, belief)
    return self.actor.action_mean(proprio, z), out, tuple(aim)

  def losses(
    self, out: VisualOutput, privileged: torch.Tensor, visible: torch.Tensor
  ) -> dict[str, torch.Tensor]:
    """Each term of L_adapt, unweighted (the obstacle terms only where one is),
    and the spread of the target latent over the window."""
    with torch.no_grad():
      z_priv = self.actor.encode(privileged)
    truth = split_privileged(privileged)
    present = truth["present"]

    def sq(name: str) -> torch.Tensor:
      return torch.sum((out.aux[name] - truth[name]) ** 2, dim=-1)

    def masked(values: torch.Tensor) -> torch.Tensor:
      return (values * present).sum() / present.sum().clamp(min=1.0)

    return {
      "latent": torch.sum((out.z - z_priv) ** 2, dim=-1).mean(),
      "ball_pos": sq("ball_pos").mean(),
      "ball_vel": sq("ball_vel").mean(),
      "obs_pos": masked(sq("obstacle_pos")),
      "obs_vel": masked(sq("obstacle_vel")),
      "obs_present": bce(out.obstacle_present[..., 0], present),
      "ball_visible": bce(out.ball_visible, visible),
      # Not a loss: the latent loss a constant (the window's mean latent) would
      # have, the yardstick of "latent". Teacher-driven stage-3 scenes measured
      # 0.84 while the first cpu run's latent loss stood at 5 (docs/training.md).
      "latent_spread": z_priv.reshape(-1, z_priv.shape[-1]).var(dim=0).sum(),
    }

  def total(self, terms: dict[str, torch.Tensor]) -> torch.Tensor:
    """L_adapt: the terms weighted by the config's lambdas."""
    c = self.cfg
    return (
      terms["latent"]
      + c.lambda_ball_pos * terms["ball_pos"]
      + c.lambda_ball_vel * terms["ball_vel"]
      + c.lambda_obs_pos * terms["obs_pos"]
      + c.lambda_obs_vel * terms["obs_vel"]
      + c.lambda_obs_present * terms["obs_present"]
      + c.lambda_ball_visible * terms["ball_visible"]
    )

  def update(
    self, frames: Frames, window_starts: list[torch.Tensor]
  ) -> dict[str, float]:
    """One optimizer step per window of the rollout and group of its envs (the
    envs drawn into ``num_mini_batches`` groups anew each update), each window run
    from the GRU state the rollout had at its start; returns the losses and the
    ball's estimation errors, averaged over the steps.

    A step per window alone is one step per iteration at seq_len = rollout length:
    400 steps in a 4.5-hour CPU run, in which the latent error rose (3.8 to 6.3
    over 15 iterations) while the teacher's share of episodes fell. Groups of envs
    give more steps from the same frames at the same cost per frame."""
    seq_len = self.seq_len
    # Only a module with ego motion reads it; frames without it suit the others.
    proprio = frames.get("proprio")
    windows = frames["depth"].shape[0] // seq_len
    num_envs = frames["depth"].shape[1]
    sums: dict[str, float] = {}
    errors = {"ball_pos_error_m": 0.0, "ball_vel_error_mps": 0.0}
    for w in range(windows):
      window = slice(w * seq_len, (w + 1) * seq_len)
      order = torch.randperm(num_envs, device=frames["depth"].device)
      groups = order.chunk(self.num_mini_batches)
      steps = windows * len(groups)
      for envs in groups:
        out = self.visual.sequence(
          frames["depth"][window][:, envs],
          frames["head"][window][:, envs],
          window_starts[w][envs],
          frames["starts"][window][:, envs],
          None if proprio is None else proprio[window][:, envs],
        )
        privileged = frames["privileged"][window][:, envs]
        terms = self.losses(out, privileged, frames["visible"][window][:, envs])
        loss = self.total(terms)
        self.optimizer.zero_grad()
        loss.backward()
        # Several processes: the step every process takes is on the mean gradient.
        data_parallel.average_gradients(self.visual)
        torch.nn.utils.clip_grad_norm_(self.visual.parameters(), 1.0)
        self.optimizer.step()
        for key, value in {**terms, "total": loss}.items():
          sums[key] = sums.get(key, 0.0) + value.item() / steps
        with torch.no_grad():
          ball_pos = out.aux["ball_pos"] - privileged[..., BALL_POS]
          ball_vel = out.aux["ball_vel"] - privileged[..., BALL_VEL]
        errors["ball_pos_error_m"] += ball_pos.norm(dim=-1).mean().item() / steps
        errors["ball_vel_error_mps"] += ball_vel.norm(dim=-1).mean().item() / steps
    return {**sums, **errors}
