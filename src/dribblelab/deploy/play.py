"""`dribble play`: watch a policy in mjlab's viewer (viser in a headless setting,
the native MuJoCo viewer where a display exists)."""

from __future__ import annotations

import os
from pathlib import Path

import torch


class ViewerPolicy:
  """Adapts an evaluation policy to the viewer's ``policy(obs) -> actions``; it
  resets a recurrent policy's state wherever an episode has just begun."""

  def __init__(self, policy, env) -> None:
    self.policy = policy
    self.env = env

  def __call__(self, obs) -> torch.Tensor:
    from dribblelab.tasks.dribble.mdp import metrics

    started = (self.env.episode_length_buf == 0).nonzero().flatten()
    if len(started):
      self.policy.reset(started)
    return self.policy.act(obs, metrics.ball_in_view(self.env) > 0)


def resolve_viewer(viewer: str) -> str:
  if viewer != "auto":
    return viewer
  has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
  return "native" if has_display else "viser"


def play(
  checkpoint: Path | None,
  policy_kind: str,
  condition: str,
  num_envs: int,
  viewer: str,
  device: str,
  num_steps: int | None = None,
  port: int = 8080,
) -> None:
  """Open the viewer on ``condition``; it runs until closed (or ``num_steps``)."""
  import mjlab.tasks  # noqa: F401
  from mjlab.rl import RslRlVecEnvWrapper
  from mjlab.viewer import NativeMujocoViewer, ViserPlayViewer

  from dribblelab.eval.policies import describe_policy, load_policy
  from dribblelab.eval.protocol import EvalConfig, validate
  from dribblelab.tasks.dribble.env_cfg import make_dribble_env_cfg
  from dribblelab.tasks.dribble.stages import CONDITIONS
  from dribblelab.train.phase1 import resolve_device

  validate(EvalConfig(conditions=(condition,), num_envs=num_envs))
  data, description = describe_policy(checkpoint, policy_kind)
  from mjlab.envs import ManagerBasedRlEnv

  cfg = make_dribble_env_cfg(
    CONDITIONS[condition], vision=description["policy"] == "deployable", play=True
  )
  cfg.scene.num_envs = num_envs
  env = ManagerBasedRlEnv(cfg, device=resolve_device(device))
  vec = RslRlVecEnvWrapper(env)
  policy = ViewerPolicy(load_policy(data, description, env, "none"), env)
  try:
    if resolve_viewer(viewer) == "native":
      NativeMujocoViewer(vec, policy).run(num_steps=num_steps)
    else:
      import viser

      server = viser.ViserServer(port=port, label="dribblelab")
      ViserPlayViewer(vec, policy, viser_server=server).run(num_steps=num_steps)
      server.stop()
  finally:
    env.close()
