"""DAgger-regularised PPO (stages 1-3 of the paper's curriculum).

L = L_PPO + lambda_imit * E_s[ || mu_theta(s) - mu_0(s) ||^2 ]

with pi_0 the frozen stage-0 policy (its own encoder included) evaluated on the
same minibatch states with the obstacle masked as absent: stage 0 never saw one, so
its encoder's weights on the obstacle inputs are untrained and its answer near an
obstacle would be arbitrary; what it knows is how to dribble with none.

rsl_rl's PPO has exactly one hook for an extra loss term on each minibatch, after
the actor's forward pass: the symmetry extension's ``compute_loss``. The imitation
term plugs into that hook, so PPO's ``update`` is used unchanged.
"""

from __future__ import annotations

import copy
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path

import torch
from rsl_rl.algorithms import PPO
from rsl_rl.models import MLPModel
from tensordict import TensorDict

from dribblelab.checkpoints import load_checkpoint
from dribblelab.policy.actor import (
  OBSTACLE_TERMS,
  PRIVILEGED_GROUP,
  PROPRIO_GROUP,
  privileged_slice,
)
from dribblelab.policy.build import check_matches
from dribblelab.policy.command_bend import bent_proprio, robot_way_blocked
from dribblelab.policy.probe import obstacle_near, obstacle_sensitivity
from dribblelab.spec import (
  BALL_POS,
  IMITATION_COEF_DEFAULT,
  OBSTACLE_POS,
  OBSTACLE_PRESENT,
)
from dribblelab.train.mixed_precision import bf16_except_outputs
from dribblelab.train.phase1 import widen_unseen_inputs


def imitation_loss(
  student_mean: torch.Tensor,
  teacher_mean: torch.Tensor,
  weight: torch.Tensor | None = None,
) -> torch.Tensor:
  """E over the batch of the squared L2 distance between action means; with
  ``weight`` [B] (0 or 1), the mean over the samples it keeps (0 if none)."""
  error = torch.sum((student_mean - teacher_mean.detach()) ** 2, dim=-1)
  if weight is None:
    return error.mean()
  return torch.sum(error * weight) / weight.sum().clamp(min=1.0)


def with_detour_command(
  observations: TensorDict, clearance_m: float, near_m: float = 0.0
) -> TensorDict:
  """``observations`` with the commanded ball velocity bent around a blocking
  obstacle (:func:`policy.command_bend.bent_proprio`), computed from the
  observations alone: the ball and obstacle in the robot frame, the command's
  direction as the target's. What a stage-0 teacher would be told to do to go
  around."""
  guided = observations.clone(recurse=False)
  guided[PROPRIO_GROUP] = bent_proprio(
    observations[PROPRIO_GROUP],
    observations[PRIVILEGED_GROUP],
    clearance_m,
    near_m,
  )
  return guided


def without_obstacle(observations: TensorDict) -> TensorDict:
  """``observations`` with every obstacle input of the privileged group at its
  'absent' value, 0 (the other groups are shared, not copied)."""
  privileged = observations[PRIVILEGED_GROUP].clone()  # [B, 11]
  for name in OBSTACLE_TERMS:
    privileged[..., privileged_slice(name)] = 0.0
  masked = observations.clone(recurse=False)
  masked[PRIVILEGED_GROUP] = privileged
  return masked


class ImitationTerm:
  """The extra-loss object rsl_rl's PPO calls on each minibatch.

  It implements the symmetry extension's interface: ``augment_batch`` (nothing to
  augment), ``compute_loss`` and the ``use_mirror_loss`` / ``mirror_loss_coeff``
  switches PPO reads.
  """

  use_mirror_loss = True

  def __init__(
    self,
    teacher: MLPModel,
    coef: float,
    gate_m: float | None = None,
    student_masked: bool = False,
    detour_clearance_m: float | None = None,
    detour_near_m: float = 0.0,
    gate_robot_way: bool = False,
  ) -> None:
    self.teacher = teacher
    self.mirror_loss_coeff = coef
    self.gate_m = gate_m
    self.student_masked = student_masked
    self.detour_clearance_m = detour_clearance_m
    self.detour_near_m = detour_near_m
    self.gate_robot_way = gate_robot_way
    self.teacher.eval()
    for parameter in self.teacher.parameters():
      parameter.requires_grad_(False)

  def augment_batch(self, batch, original_batch_size: int) -> None:
    del batch, original_batch_size

  def compute_loss(
    self, actor: MLPModel, batch, original_batch_size: int
  ) -> torch.Tensor:
    observations: TensorDict = batch.observations[:original_batch_size]
    masked = without_obstacle(observations)
    told = masked
    if self.detour_clearance_m is not None:
      # The teacher is told the command bent around the blocker: its answer then
      # depends on where the obstacle is, and matching it means reading it.
      told = without_obstacle(
        with_detour_command(observations, self.detour_clearance_m, self.detour_near_m)
      )
    with torch.no_grad():
      teacher_mean = self.teacher(told)
    if self.student_masked:
      # Both read the state with the obstacle absent: the term asks the student to
      # dribble like the teacher where there is no obstacle, and says nothing of how
      # it should answer one, so matching it no longer pays for ignoring obstacles.
      return imitation_loss(actor(masked), teacher_mean)
    return imitation_loss(
      actor.output_mean[:original_batch_size],
      teacher_mean,
      self.sample_weight(observations[PRIVILEGED_GROUP]),
    )

  def sample_weight(self, privileged: torch.Tensor) -> torch.Tensor | None:
    """[B] 1 on the samples the term imitates on, 0 on those left to PPO alone;
    None: all of them."""
    kept = None
    if self.gate_m is not None:
      # The teacher never saw an obstacle: near one, imitating it teaches the
      # student to ignore the obstacle.
      kept = ~obstacle_near(privileged, self.gate_m)
    if self.gate_robot_way:
      # The teacher walks straight at the ball, also where that way runs through
      # the blocker: the touches of issue 25's static trials.
      way_clear = ~robot_way_blocked(
        privileged[..., BALL_POS][..., :2],
        privileged[..., OBSTACLE_POS],
        privileged[..., OBSTACLE_PRESENT].squeeze(-1) > 0.5,
      )
      kept = way_clear if kept is None else kept & way_clear
    return None if kept is None else kept.float()


class DaggerPPO(PPO):
  """PPO with an optional frozen teacher. Without one it is plain PPO (stage 0)."""

  def __init__(
    self,
    *args,
    imitation_coef: float = IMITATION_COEF_DEFAULT,
    imitation_gate_m: float | None = None,
    imitation_student_masked: bool = False,
    imitation_detour_m: float | None = None,
    imitation_detour_near_m: float = 0.0,
    imitation_gate_robot_way: bool = False,
    imitation_warmup_iterations: int = 0,
    imitation_warmup_lr: float = 5.0e-4,
    init_checkpoint: str | None = None,
    teacher_checkpoint: str | None = None,
    freeze_encoder: bool = False,
    update_precision: str = "fp32",
    **kwargs,
  ) -> None:
    super().__init__(*args, **kwargs)
    if update_precision not in ("fp32", "bf16"):
      raise ValueError(
        f"update_precision must be fp32 or bf16, got '{update_precision}'"
      )
    self.update_precision = update_precision
    self.imitation_coef = imitation_coef
    self.imitation_gate_m = imitation_gate_m
    self.imitation_student_masked = imitation_student_masked
    self.imitation_detour_m = imitation_detour_m
    self.imitation_detour_near_m = imitation_detour_near_m
    self.imitation_gate_robot_way = imitation_gate_robot_way
    self.imitation_warmup_iterations = imitation_warmup_iterations
    self.imitation_warmup_lr = imitation_warmup_lr
    self.iteration = 0
    """Updates done in this stage (the runner sets it on resume)."""
    self._ppo_learning_rate: float | None = None
    self.teacher: MLPModel | None = None
    if init_checkpoint:
      path = Path(init_checkpoint)
      self.start_from(load_checkpoint(path, "init_checkpoint"), path, "init_checkpoint")
    if teacher_checkpoint:
      path = Path(teacher_checkpoint)
      data = load_checkpoint(path, "teacher_checkpoint")
      self.teacher_from(data, path, "teacher_checkpoint")
    if freeze_encoder:
      # The robust fine-tune: the latent phase 2 learned stays the one the actor
      # reads. Adam skips parameters without a gradient.
      for parameter in self.actor.encoder.parameters():
        parameter.requires_grad_(False)
    self._probe_generator = torch.Generator().manual_seed(0)

  def start_from(self, data: dict, path: Path, what: str) -> dict[str, int]:
    """Start the stage from the previous stage's actor and critic in ``data`` (read
    from ``path``, named ``what`` in errors), their never-varied inputs widened
    (:func:`widen_unseen_inputs`); returns how many inputs each model widened.
    `dribble train` calls it with the checkpoint it read up front, mjlab's own
    ``train`` through the agent config's ``init_checkpoint``."""
    widened = {}
    # The stage's own command bend (its variant's) wins over the one it starts from.
    bend = self.get_policy().command_bend
    for name, model, key in (
      ("actor", self.get_policy(), "actor_state_dict"),
      ("critic", self.critic, "critic_state_dict"),
    ):
      check_matches(data, model, path, what, key)
      model.load_state_dict(data[key])
      widened[name] = widen_unseen_inputs(model)
    self.get_policy().set_command_bend(*bend)
    return widened

  def teacher_from(self, data: dict, path: Path, what: str) -> None:
    """Attach the frozen teacher whose actor ``data`` holds (read from ``path``):
    a copy of this actor's architecture with its weights. With the agent config's
    ``teacher_checkpoint``, mjlab's own ``train`` (and its ``--gpu-ids``, one
    teacher per process) runs stages 1-3 and the robust fine-tune as `dribble
    train` does."""
    check_matches(data, self.get_policy(), path, what)
    teacher = copy.deepcopy(self.get_policy())
    teacher.load_state_dict(data["actor_state_dict"])
    # The teacher reads the command it is given: the imitation term tells it the
    # bend where the variant asks (``imitation_detour_m``), it never bends twice.
    teacher.set_command_bend(0.0, 0.0)
    self.set_teacher(teacher)

  def set_teacher(self, teacher: MLPModel) -> None:
    """Attach the frozen stage-0 policy; its parameters never change."""
    self.teacher = teacher.to(self.device)
    self.symmetry = ImitationTerm(  # type: ignore[assignment]
      self.teacher,
      self.imitation_coef,
      self.imitation_gate_m,
      self.imitation_student_masked,
      self.imitation_detour_m,
      self.imitation_detour_near_m,
      self.imitation_gate_robot_way,
    )

  def update(self) -> dict[str, float]:
    # The rollout's observations, before the update: the policy that acted on them.
    sensitivity = obstacle_sensitivity(
      self.get_policy(),
      self.storage.observations.flatten(0, 1),
      self._probe_generator,
    )
    with self._update_compute():
      losses = self._update_by_phase()
    self.iteration += 1
    if sensitivity == sensitivity:  # NaN where no obstacle came near (stages 0-1)
      losses["obstacle_sensitivity"] = sensitivity
    if "symmetry" in losses:
      losses["imitation"] = losses.pop("symmetry")
    return losses

  def _update_compute(self) -> AbstractContextManager:
    """fp32, or bf16 with every model's output layer in fp32 (``mixed_precision``)."""
    if self.update_precision == "fp32":
      return nullcontext()
    models = [self.actor, self.critic]
    if self.teacher is not None:
      models.append(self.teacher)
    return bf16_except_outputs(models)

  def _update_by_phase(self) -> dict[str, float]:
    """DAgger's supervised update during the warm-up iterations, PPO's after."""
    if self.teacher is not None and self.iteration < self.imitation_warmup_iterations:
      if self._ppo_learning_rate is None:
        self._ppo_learning_rate = self.learning_rate
      # Logged as the step size, which it is for these iterations.
      self.learning_rate = self.imitation_warmup_lr
      losses = self._imitation_update()
    else:
      if self._ppo_learning_rate is not None:
        # PPO resumes at the step size its own schedule had reached.
        self.learning_rate, self._ppo_learning_rate = self._ppo_learning_rate, None
        for group in self.optimizer.param_groups:
          group["lr"] = self.learning_rate
      losses = super().update()
    return losses

  def _imitation_update(self) -> dict[str, float]:
    """DAgger's own update, for the stage's first iterations: over the states of
    the student's own rollout, the actor regresses on the teacher's actions (the
    imitation term alone, no surrogate, no entropy) at a fixed step size, and the
    critic learns the values of what the student does, as in PPO.

    Why: supervised regression on the guided teacher taught the obstacle response
    that PPO with the term beside it trained away (docs/training.md, "Around the
    blocker")."""
    assert self.symmetry is not None, "the imitation update needs the teacher"
    for group in self.optimizer.param_groups:
      group["lr"] = self.imitation_warmup_lr
    imitation_sum = value_sum = 0.0
    updates = 0
    for batch in self.storage.mini_batch_generator(
      self.num_mini_batches, self.num_learning_epochs
    ):
      size = batch.observations.batch_size[0]
      self.actor(batch.observations, stochastic_output=True)
      imitation = self.symmetry.compute_loss(self.actor, batch, size)
      values = self.critic(batch.observations)
      value_loss = (batch.returns - values).pow(2).mean()
      loss = self.imitation_coef * imitation + self.value_loss_coef * value_loss
      self.optimizer.zero_grad()
      loss.backward()
      torch.nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
      torch.nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
      self.optimizer.step()
      imitation_sum += imitation.item()
      value_sum += value_loss.item()
      updates += 1
    self.storage.clear()
    return {
      "value": value_sum / updates,
      "surrogate": 0.0,
      "entropy": 0.0,
      "imitation": imitation_sum / updates,
    }
