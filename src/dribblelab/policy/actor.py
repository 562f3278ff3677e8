"""The phase-1 policy: a privileged encoder feeding an MLP actor.

``z = encoder(privileged)`` with ``privileged`` the ball and nearest obstacle in the
robot frame (11 values); the actor is an MLP on ``[normalize(proprio), z]`` whose
output is the mean of a Gaussian over the 21 body-joint targets. That input layout
is the contract with phase 2: only the producer of ``z`` changes.
"""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP, EmpiricalNormalization, HiddenState
from tensordict import TensorDict

from dribblelab.policy.command_bend import bent_proprio
from dribblelab.spec import (
  ACTION_INIT_STD,
  OBSTACLE_TERMS,
  PRIVILEGED_LAYOUT,
  privileged_slice,
)

__all__ = [
  "LATENT_DIM",
  "OBSTACLE_TERMS",
  "PRIVILEGED_GROUP",
  "PRIVILEGED_LAYOUT",
  "PROPRIO_GROUP",
  "PrivilegedEncoderModel",
  "privileged_slice",
]

PROPRIO_GROUP = "actor"
PRIVILEGED_GROUP = "privileged"
LATENT_DIM = 64
COMMAND_BEND_KEY = "command_bend_buffer"
"""The actor's buffer [2]: the clearance and near distance (m) of its command bend."""
HIDDEN_DIMS = (512, 256, 128)
"""Hidden layers of the actor MLP (and of the critic, which rl_cfg builds alike)."""
ACTIVATION = "elu"
ENCODER_HIDDEN_DIMS = (128,)
"""Hidden layers of the privileged encoder MLP."""
ACTOR_OBS_GROUPS = {"actor": (PROPRIO_GROUP, PRIVILEGED_GROUP)}
"""The actor reads proprioception and the privileged group, in this order."""


def action_distribution_cfg() -> dict:
  """rsl_rl's Gaussian over the joint targets, one learned std for all joints."""
  return {
    "class_name": "GaussianDistribution",
    "init_std": ACTION_INIT_STD,
    "std_type": "scalar",
  }


class PrivilegedEncoderModel(MLPModel):
  """rsl_rl's MLP model with a privileged encoder in front of the actor MLP.

  Only proprioception is normalised (rsl_rl's empirical normaliser). The privileged
  group enters the encoder raw: it is already in metres and m/s, and in stage 0 its
  obstacle entries never vary, so a running normaliser would divide them by ~0 once
  obstacles appear in stages 2 and 3.
  """

  def __init__(
    self,
    obs: TensorDict,
    obs_groups: dict[str, list[str]],
    obs_set: str,
    output_dim: int,
    hidden_dims: tuple[int, ...] | list[int] = HIDDEN_DIMS,
    activation: str = ACTIVATION,
    obs_normalization: bool = True,
    distribution_cfg: dict | None = None,
    latent_dim: int = LATENT_DIM,
    encoder_hidden_dims: tuple[int, ...] | list[int] = ENCODER_HIDDEN_DIMS,
    command_bend_m: float = 0.0,
    command_bend_near_m: float = 0.0,
  ) -> None:
    groups = list(obs_groups[obs_set])
    if groups != [PROPRIO_GROUP, PRIVILEGED_GROUP]:
      raise ValueError(
        f"PrivilegedEncoderModel needs obs_groups['{obs_set}'] == "
        f"['{PROPRIO_GROUP}', '{PRIVILEGED_GROUP}'], got {groups}."
      )
    self.proprio_dim = int(obs[PROPRIO_GROUP].shape[-1])
    self.privileged_dim = int(obs[PRIVILEGED_GROUP].shape[-1])
    self.latent_dim = latent_dim
    super().__init__(
      obs,
      obs_groups,
      obs_set,
      output_dim,
      hidden_dims,
      activation,
      obs_normalization,
      distribution_cfg,
    )
    if obs_normalization:
      self.obs_normalizer = EmpiricalNormalization(self.proprio_dim)
    self.encoder = MLP(self.privileged_dim, latent_dim, encoder_hidden_dims, activation)
    # A buffer, so a checkpoint carries it and every loader (evaluation, phase 2,
    # the export) rebuilds the actor that was trained; checkpoints from before it
    # existed load with the value the model was built with (no bend).
    self.register_buffer(
      COMMAND_BEND_KEY,
      torch.tensor([command_bend_m, command_bend_near_m], dtype=torch.float64),
    )
    # Its values as Python floats, read on every forward without touching the
    # buffer's device; kept equal to it by set_command_bend and by loading.
    self._bend = (float(command_bend_m), float(command_bend_near_m))

  def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
    # ``state_dict`` is load_state_dict's own copy: the caller's stays as it was.
    state_dict.setdefault(prefix + COMMAND_BEND_KEY, getattr(self, COMMAND_BEND_KEY))
    super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
    clearance, near = getattr(self, COMMAND_BEND_KEY).tolist()
    self._bend = (clearance, near)

  @property
  def command_bend(self) -> tuple[float, float]:
    """(clearance, near) in metres of the planning layer in front of the MLP
    (:mod:`policy.command_bend`); (0, 0): none, the paper's straight command."""
    return self._bend

  @property
  def bends(self) -> bool:
    """Whether this actor bends its command at all."""
    return self._bend[0] > 0.0

  def set_command_bend(self, clearance_m: float, near_m: float) -> None:
    buffer = getattr(self, COMMAND_BEND_KEY)
    buffer.copy_(torch.tensor([clearance_m, near_m], dtype=buffer.dtype))
    self._bend = (float(clearance_m), float(near_m))

  def told_proprio(self, proprio: torch.Tensor, belief: torch.Tensor) -> torch.Tensor:
    """The proprioception the MLP reads: ``proprio`` with its command bent around
    the obstacle of ``belief`` [B, 11] (the truth, or the visual module's estimate,
    in the privileged layout) where this actor bends it; else ``proprio``."""
    if not self.bends:
      return proprio
    return bent_proprio(proprio, belief, *self._bend)

  def _get_latent_dim(self) -> int:
    return self.proprio_dim + self.latent_dim

  def encode(self, privileged: torch.Tensor) -> torch.Tensor:
    """The privileged latent z [B, 64]."""
    return self.encoder(privileged)

  def actor_input(self, proprio: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """[normalize(proprio), z]: the input whose layout phase 2 keeps."""
    return torch.cat([self.obs_normalizer(proprio), z], dim=-1)

  def action_mean(self, proprio: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """Deterministic action (the Gaussian's mean) for a given latent."""
    out = self.mlp(self.actor_input(proprio, z))
    return self.distribution.deterministic_output(out) if self.distribution else out

  def get_latent(
    self,
    obs: TensorDict,
    masks: torch.Tensor | None = None,
    hidden_state: HiddenState = None,
  ) -> torch.Tensor:
    del masks, hidden_state
    privileged = obs[PRIVILEGED_GROUP]
    proprio = self.told_proprio(obs[PROPRIO_GROUP], privileged)
    return self.actor_input(proprio, self.encode(privileged))

  def update_normalization(self, obs: TensorDict) -> None:
    if self.obs_normalization:
      told = self.told_proprio(obs[PROPRIO_GROUP], obs[PRIVILEGED_GROUP])
      self.obs_normalizer.update(told)  # type: ignore[operator]

  def as_jit(self) -> nn.Module:
    raise NotImplementedError("Use `dribble export` for this model.")

  def as_onnx(self, verbose: bool) -> nn.Module:
    raise NotImplementedError("Use `dribble export` for this model.")
