"""MP4s of trials: the chase camera with the head depth image inset.

Rendered by MuJoCo Warp's own renderer, which runs on the CPU too: no GPU, display
or OpenGL needed.
"""

from __future__ import annotations

from pathlib import Path

import imageio.v2 as imageio
import torch

from dribblelab.eval.frames import (
  INSET_SCALE,
  TrialVideoRecorder,
  chase_rgb,
  compose,
  depth_frames,
)

__all__ = [
  "INSET_SCALE",
  "TrialVideoRecorder",
  "chase_rgb",
  "compose",
  "depth_frames",
  "render_trial",
]


def render_trial(
  checkpoint: Path | None,
  policy_kind: str,
  condition: str,
  seed: int,
  trial: int,
  seconds: float,
  out: Path,
  device: str = "cpu",
  sim: str = "auto",
) -> Path:
  """One evaluation trial, rendered for at most ``seconds`` (or until it ends)."""
  from dribblelab.errors import DribbleError
  from dribblelab.eval.policies import BaselinePolicy, describe_policy, load_policy
  from dribblelab.eval.protocol import EvalConfig, build_eval_env, outcome_of, validate
  from dribblelab.tasks.dribble.mdp import metrics
  from dribblelab.tasks.dribble.mdp.scene_sampler import trial_scene, trial_seed
  from dribblelab.tasks.dribble.stages import CONDITIONS

  validate(EvalConfig(conditions=(condition,)))
  if seconds <= 0:
    raise DribbleError(f"--seconds must be positive, got {seconds}.")
  data, description = describe_policy(checkpoint, policy_kind)
  env = build_eval_env(condition, 1, device, vision=True, video=True, sim=sim)
  try:
    policy = load_policy(data, description, env, "none")
    term = env.command_manager.get_term("target")
    env.reset()
    term.set_next_scenes(
      torch.tensor([0]), trial_scene(CONDITIONS[condition], condition, seed, trial)
    )
    if isinstance(policy, BaselinePolicy):  # the noise `dribble eval` gives it
      policy.seed_trials([0], [trial_seed(f"{condition}/noise", seed, trial)])
    ids = torch.tensor([0], device=env.device)
    obs, _ = env.reset(env_ids=ids)
    policy.reset(ids)
    out.mkdir(parents=True, exist_ok=True)
    partial = out / f"{condition}_s{seed}_t{trial}.partial.mp4"
    fps = round(1.0 / env.step_dt)
    outcome = "unfinished"
    with imageio.get_writer(partial, fps=fps, macro_block_size=8) as writer:
      for _ in range(round(seconds * fps)):
        actions = policy.act(obs, metrics.ball_in_view(env) > 0)
        obs, _, terminated, timed_out, _ = env.step(actions.to(env.device))
        writer.append_data(
          compose(chase_rgb(env)[0], depth_frames(env)[0].cpu().numpy())
        )
        if bool((terminated | timed_out)[0]):
          outcome = outcome_of(env, 0)
          break
    final = out / f"{condition}_s{seed}_t{trial}_{outcome}.mp4"
    partial.replace(final)
    return final
  finally:
    env.close()
