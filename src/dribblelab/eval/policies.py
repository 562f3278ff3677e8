"""What evaluation can run: a phase-1 checkpoint, the deployable depth policy, or
a random or zero baseline. Each adapter maps an env observation dict to actions."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, get_args

import torch

from dribblelab.checkpoints import checkpoint_meta, infer_kind, load_checkpoint
from dribblelab.configs import PolicyKind
from dribblelab.errors import DribbleError
from dribblelab.policy.build import (
  actor_from_checkpoint,
  head_aim_offset_of,
  latent_source_of,
  load_visual,
)
from dribblelab.policy.visual import (
  acting_estimate,
  estimate_with_ball,
  oracle_estimate,
)
from dribblelab.shipped import KIND_OF_NAME, SHIPPED_NAMES, shipped_checkpoint
from dribblelab.spec import BALL_POS, LatentSource
from dribblelab.tasks.dribble.env_cfg import HEAD_GROUP

POLICY_KINDS: tuple[str, ...] = get_args(PolicyKind)


@dataclass
class Estimates:
  """A policy's own estimates of the scene, robot frame (same layout as the
  privileged observation): ball pos [B, 3], ball vel [B, 3], obstacle pos [B, 2],
  obstacle vel [B, 2]."""

  ball_pos: torch.Tensor
  ball_vel: torch.Tensor
  obstacle_pos: torch.Tensor
  obstacle_vel: torch.Tensor


class EvalPolicy(Protocol):
  kind: str

  def reset(self, env_ids: torch.Tensor) -> None: ...

  def act(
    self, obs: dict[str, torch.Tensor], in_view: torch.Tensor
  ) -> torch.Tensor: ...

  def estimates(self) -> Estimates | None: ...


class BaselinePolicy:
  """Uniform random actions in [-1, 1], or all zeros (the home pose).

  Each env draws its noise from its own generator, reseeded per trial by
  :meth:`seed_trials`: a trial's actions then depend on the trial alone, not on
  which env runs it or what ran before, so a resumed evaluation matches an
  uninterrupted one."""

  def __init__(
    self, kind: str, num_actions: int, num_envs: int = 1, seed: int = 0
  ) -> None:
    self.kind = kind
    self.num_actions = num_actions
    self.generators = [torch.Generator().manual_seed(seed + i) for i in range(num_envs)]

  def seed_trials(self, env_ids: list[int], seeds: list[int]) -> None:
    """Start the noise of env ``env_ids[i]`` from ``seeds[i]``."""
    for env_id, seed in zip(env_ids, seeds, strict=True):
      self.generators[env_id].manual_seed(seed)

  def reset(self, env_ids: torch.Tensor) -> None:
    del env_ids

  def act(self, obs: dict[str, torch.Tensor], in_view: torch.Tensor) -> torch.Tensor:
    del in_view
    batch = obs["actor"].shape[0]
    if self.kind == "zero":
      return torch.zeros(batch, self.num_actions)
    noise = [torch.rand(self.num_actions, generator=g) for g in self.generators]
    return torch.stack(noise[:batch]) * 2.0 - 1.0

  def estimates(self) -> Estimates | None:
    return None


class PrivilegedPolicy:
  """A phase-1 stage checkpoint: the actor on [proprio, z_priv]."""

  kind = "privileged"

  def __init__(self, actor: torch.nn.Module) -> None:
    self.actor = actor.eval()

  def reset(self, env_ids: torch.Tensor) -> None:
    del env_ids

  @torch.no_grad()
  def act(self, obs: dict[str, torch.Tensor], in_view: torch.Tensor) -> torch.Tensor:
    del in_view
    return self.actor(obs)  # a bending actor bends around the true obstacle

  def estimates(self) -> Estimates | None:
    return None


class DeployableEvalPolicy:
  """Evaluation adapter for a distilled checkpoint: the visual module and the
  frozen actor, with the head aimed from the module's ball estimate.

  ``out_of_view == "none"``: depth only, at every step. ``"ground-truth"`` (the
  paper): while the ball is out of the camera's view the true ball position
  replaces the module's estimate of it, and only it. The substituted estimate
  (true ball position; the module's ball velocity, obstacle and presence) is
  mapped to the latent by the phase-1 encoder, the map the actor was trained
  on, and the head aims at that same position.
  """

  kind = "deployable"

  def __init__(
    self,
    visual,
    actor,
    head,
    out_of_view: str,
    oracle: tuple[str, ...] = (),
    latent_source: LatentSource = "module",
  ) -> None:
    self.visual, self.actor, self.out_of_view = visual.eval(), actor.eval(), out_of_view
    self.head = head
    self.latent_source = latent_source
    """The module's own latent, or the phase-1 encoder's on its estimate."""
    self.oracle = oracle
    """Privileged terms replaced by the truth (:func:`visual.oracle_estimate`)."""
    self.hidden: torch.Tensor | None = None
    self._estimates = None

  def reset(self, env_ids: torch.Tensor) -> None:
    if self.hidden is not None:
      self.hidden[env_ids] = 0.0

  @torch.no_grad()
  def act(self, obs, in_view: torch.Tensor) -> torch.Tensor:
    depth = obs["depth"]
    if self.hidden is None:
      self.hidden = self.visual.initial_hidden(depth.shape[0], depth.device)
    out = self.visual.step(depth, obs[HEAD_GROUP], self.hidden, obs["actor"])
    self.hidden = out.hidden
    truth = obs["privileged"]
    if self.oracle:
      z, ball_pos, visible, belief = oracle_estimate(
        out, self.out_of_view, truth, in_view, self.actor.encode, self.oracle
      )
    else:
      z, ball_pos, visible = acting_estimate(
        out,
        self.out_of_view,
        truth[:, BALL_POS],
        in_view,
        self.actor.encode,
        self.latent_source,
      )
      belief = None
    self.head.set_ball_estimate(ball_pos, visible)
    self._estimates = Estimates(
      out.aux["ball_pos"],
      out.aux["ball_vel"],
      out.aux["obstacle_pos"],
      out.aux["obstacle_vel"],
    )
    proprio = obs["actor"]
    if self.actor.bends:
      # Around the obstacle of the estimate it acts on: the module's, on depth
      # only (:mod:`policy.command_bend`).
      if belief is None:
        belief = estimate_with_ball(out, ball_pos)
      proprio = self.actor.told_proprio(proprio, belief)
    return self.actor.action_mean(proprio, z)

  def estimates(self):
    return self._estimates


def with_command_bend(actor, command_bend_m: float):
  """``actor``, told to bend its command ``command_bend_m`` around the obstacle it
  reads where that is > 0 (``dribble eval --command-bend``); else as trained."""
  if command_bend_m > 0.0:
    actor.set_command_bend(command_bend_m, command_bend_m)
  return actor


def deployable_eval_policy(
  data: dict[str, Any],
  env,
  path: Path,
  out_of_view: str,
  oracle: tuple[str, ...] = (),
  command_bend_m: float = 0.0,
):
  head = env.action_manager.get_term("head")
  if head.cfg.mode != "estimate":
    raise DribbleError(
      f"the deployable policy aims the head itself, but this env's head is in "
      f"'{head.cfg.mode}' mode: build the env with vision=True."
    )
  actor = with_command_bend(actor_from_checkpoint(data, env, path), command_bend_m)
  visual = load_visual(data, path, env.device)
  latent_source = latent_source_of(data, path)
  head.set_aim_pitch_offset(head_aim_offset_of(data))
  return DeployableEvalPolicy(visual, actor, head, out_of_view, oracle, latent_source)


def describe_policy(
  checkpoint: Path | None, kind: str
) -> tuple[dict[str, Any] | None, dict[str, Any]]:
  """Read the checkpoint (if any) and settle which kind of policy it is."""
  if kind not in POLICY_KINDS:
    raise DribbleError(
      f"unknown --policy {kind}: choose one of {', '.join(POLICY_KINDS)}."
    )
  if kind in ("random", "zero"):
    if checkpoint is not None:
      raise DribbleError(
        f"--policy {kind} takes no CHECKPOINT: drop it or pick another --policy."
      )
    return None, {"policy": kind, "checkpoint": None}
  if kind in SHIPPED_NAMES:
    if checkpoint is not None:
      raise DribbleError(
        f"--policy {kind} is the policy shipped with dribblelab and takes no "
        "CHECKPOINT: drop it, or pass --policy auto to evaluate your checkpoint."
      )
    checkpoint = shipped_checkpoint(kind)
    kind = KIND_OF_NAME[kind]
  if checkpoint is None:
    raise DribbleError(f"--policy {kind} needs a CHECKPOINT argument.")
  data = load_checkpoint(checkpoint, "checkpoint")
  found = infer_kind(data)
  if kind == "auto":
    kind = found
  elif kind != found:
    raise DribbleError(
      f"checkpoint '{checkpoint}' holds a {found} policy, not a {kind} one: "
      f"pass --policy {found} or another checkpoint."
    )
  description = {
    "policy": kind,
    "checkpoint": str(checkpoint),
    "checkpoint_meta": _plain(checkpoint_meta(data)),
  }
  if kind == "deployable":
    description["latent_source"] = latent_source_of(data, Path(checkpoint))
    description["head_aim_offset_rad"] = head_aim_offset_of(data)
  return data, description


def load_policy(
  data: dict[str, Any] | None,
  description: dict[str, Any],
  env,
  out_of_view: str,
  oracle: tuple[str, ...] = (),
  command_bend_m: float = 0.0,
) -> EvalPolicy:
  """Build the policy that :func:`describe_policy` settled on, for this env;
  ``command_bend_m`` > 0 gives its actor the planning layer of
  :mod:`policy.command_bend` (clearance and near distance both that), in place of
  the one it was trained with, if any."""
  kind = description["policy"]
  num_actions = env.action_manager.total_action_dim
  if kind in ("random", "zero"):
    return BaselinePolicy(kind, num_actions, env.num_envs)
  assert data is not None
  path = Path(description["checkpoint"])
  if kind == "privileged":
    actor = actor_from_checkpoint(data, env, path)
    return PrivilegedPolicy(with_command_bend(actor, command_bend_m))
  return deployable_eval_policy(data, env, path, out_of_view, oracle, command_bend_m)


def _plain(meta: dict[str, Any]) -> dict[str, Any]:
  """Metadata reduced to what JSON can hold."""
  return {
    k: v for k, v in meta.items() if isinstance(v, (str, int, float, bool, type(None)))
  }
