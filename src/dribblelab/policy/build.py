"""The trained models, built from checkpoints: the phase-1 actor and the phase-2
visual module, checked against the task they are loaded for."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, cast

import torch
from tensordict import TensorDict

from dribblelab.checkpoints import checkpoint_meta, load_checkpoint
from dribblelab.errors import DribbleError

# The module, not its names: importing it imports mjlab, which loads the tasks,
# whose module-in-the-loop term imports this module while visual is half-built.
from dribblelab.policy import visual as visual_module
from dribblelab.policy.actor import (
  ACTOR_OBS_GROUPS,
  COMMAND_BEND_KEY,
  PrivilegedEncoderModel,
  action_distribution_cfg,
)
from dribblelab.spec import (
  CNN_ACTIVATIONS,
  LATENT_SOURCES,
  CnnActivation,
  LatentSource,
)


def check_matches(
  data: dict[str, Any], model, path: Path, what: str, key_name: str = "actor_state_dict"
) -> None:
  """Refuse a checkpoint whose observation or action sizes differ from the task."""
  if key_name not in data:
    raise DribbleError(
      f"{what} '{path}' has no '{key_name}': it is not a phase-1 stage checkpoint."
    )
  for key, tensor in model.state_dict().items():
    if key.endswith(COMMAND_BEND_KEY):
      continue  # older checkpoints lack it and load without a bend
    got = data[key_name].get(key)
    if got is None or tuple(got.shape) != tuple(tensor.shape):
      found = "missing" if got is None else tuple(got.shape)
      raise DribbleError(
        f"{what} '{path}' does not fit this task: '{key}' is {found}, the task needs "
        f"{tuple(tensor.shape)} (other observation or action sizes); use a checkpoint "
        "of this project's phase-1 policy."
      )


def build_actor(obs, num_actions: int):
  """A fresh phase-1 actor for observations ``obs`` (dict or TensorDict), of the
  architecture the runner trains (the same constants configure both)."""
  batch = next(iter(obs.values())).shape[0]
  obs_td = (
    obs if isinstance(obs, TensorDict) else TensorDict(dict(obs), batch_size=[batch])
  )
  groups = {k: list(v) for k, v in ACTOR_OBS_GROUPS.items()}
  return PrivilegedEncoderModel(
    obs_td, groups, "actor", num_actions, distribution_cfg=action_distribution_cfg()
  )


def actor_from_checkpoint(data: dict[str, Any], env, path: Path):
  """The phase-1 actor of a checkpoint, for an unwrapped mjlab env."""
  obs = env.observation_manager.compute()
  actor = build_actor(obs, env.action_manager.total_action_dim)
  check_matches(data, actor, path, "checkpoint")
  actor.load_state_dict(data["actor_state_dict"])
  return actor.to(env.device).eval()


def read_phase2_checkpoint(path: Path, option: str) -> dict[str, Any]:
  """The phase-2 checkpoint ``path`` given to ``option`` (``--init-visual`` ...):
  refused unless it holds a visual module and the actor it was distilled beside,
  as every phase-2 checkpoint and shipped deployable policy does."""
  data = load_checkpoint(path, f"{option} checkpoint")
  if "visual_state_dict" not in data or "actor_state_dict" not in data:
    raise DribbleError(
      f"{option} '{path}' is not a phase-2 checkpoint: pass a "
      "RUN/phase2/model_<it>.pt, final.pt or a shipped deployable policy."
    )
  return data


def module_fits_encoder(
  visual_data: dict[str, Any], actor_data: dict[str, Any]
) -> bool:
  """Whether the module of phase-2 checkpoint ``visual_data`` was trained to give
  the latent of the encoder of ``actor_data``'s actor: the actor it was distilled
  beside has that encoder, weight for weight (a fine-tune that froze it keeps it)."""
  trained_for, now = visual_data["actor_state_dict"], actor_data["actor_state_dict"]
  encoder = [key for key in now if key.startswith("encoder.")]
  return bool(encoder) and all(
    key in trained_for and torch.equal(trained_for[key], now[key]) for key in encoder
  )


def _phase2_config(data: dict[str, Any]) -> dict[str, Any]:
  """The config a phase-2 checkpoint's run was trained with ({} for none)."""
  return checkpoint_meta(data).get("config") or {}


def _named_phase2_setting(
  data: dict[str, Any],
  path: Path,
  key: str,
  default: str,
  known: tuple[str, ...],
  what: str,
) -> str:
  """Setting ``key`` of a phase-2 checkpoint's config, one of ``known`` names
  (``default`` for checkpoints from before the setting existed); a name this
  version does not know is refused."""
  value = _phase2_config(data).get(key, default)
  if value not in known:
    raise DribbleError(
      f"'{path}' names {what} '{value}', which this version does not know "
      f"({', '.join(known)}): use a checkpoint of this version's phase 2."
    )
  return value


def cnn_activation_of(data: dict[str, Any], path: Path) -> CnnActivation:
  """The CNN activation a phase-2 checkpoint's module was trained with: its phase
  2's ``cnn_activation`` (``elu`` for checkpoints from before the setting existed).
  Activations hold no weights, so the state dict alone cannot tell."""
  return cast(
    CnnActivation,
    _named_phase2_setting(
      data, path, "cnn_activation", "elu", CNN_ACTIVATIONS, "CNN activation"
    ),
  )


def ego_motion_of(data: dict[str, Any]) -> bool:
  """Whether a phase-2 checkpoint's module reads the robot's own motion beside its
  frames: its phase 2's ``module_ego_motion`` (no for checkpoints from before the
  setting existed)."""
  return bool(_phase2_config(data).get("module_ego_motion", False))


def load_visual(data: dict[str, Any], path: Path, device: str):
  """The visual module of phase-2 checkpoint ``data``, built as it was trained:
  its CNN activation, and whether it reads the robot's own motion."""
  visual = visual_module.VisualAdaptationModule(
    cnn_activation_of(data, path), ego_motion_of(data)
  )
  try:
    visual.load_state_dict(data["visual_state_dict"])
  except (RuntimeError, KeyError) as exc:
    raise DribbleError(
      f"'{path}' holds a visual module of another architecture ({type(exc).__name__}); "
      "retrain phase 2 with this version."
    ) from exc
  return visual.to(device)


def latent_source_of(data: dict[str, Any], path: Path) -> LatentSource:
  """Where a distilled checkpoint's deployable policy takes its latent from: the
  ``latent_source`` its phase 2 was configured with (``module`` for checkpoints
  from before the setting existed)."""
  return cast(
    LatentSource,
    _named_phase2_setting(
      data, path, "latent_source", "module", LATENT_SOURCES, "latent source"
    ),
  )


def head_aim_offset_of(data: dict[str, Any]) -> float:
  """How far above the module's ball estimate (rad) a distilled checkpoint's
  deployable policy aims the head: its phase 2's ``head_aim_offset_deg`` (0 for
  checkpoints from before the setting existed)."""
  return math.radians(float(_phase2_config(data).get("head_aim_offset_deg", 0.0)))
