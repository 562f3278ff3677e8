"""MP4s of trials: the chase camera with the head depth image inset.

Rendered by MuJoCo Warp's own renderer, which runs on the CPU too: no GPU, display
or OpenGL needed.
"""

from __future__ import annotations

from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import torch

INSET_SCALE = 2
"""The 108x192 depth image is shown at half size (54x96) in the top-right corner."""


def depth_frames(env) -> torch.Tensor:
  """Preprocessed head depth [B, 1, H, W] in [0, 1] (as the policy sees it)."""
  from dribblelab.tasks.dribble import env_cfg
  from dribblelab.tasks.dribble.mdp import observations

  return observations.depth_image(
    env, env_cfg.DEPTH_SENSOR, env_cfg.DEPTH_NEAR_M, env_cfg.DEPTH_FAR_M
  )


def compose(rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
  """The chase frame [H, W, 3] uint8 with the depth image [1, h, w] inset."""
  frame = rgb[..., :3].copy()
  inset = ((1.0 - depth[0, ::INSET_SCALE, ::INSET_SCALE]) * 255).astype(np.uint8)
  h, w = inset.shape
  frame[2 : h + 4, -w - 4 : -2] = 255  # a white border
  frame[3 : h + 3, -w - 3 : -3] = inset[..., None]
  return frame


def chase_rgb(env) -> np.ndarray:
  from dribblelab.tasks.dribble import env_cfg

  rgb = env.scene[env_cfg.CHASE_SENSOR].data.rgb
  assert rgb is not None
  return rgb.cpu().numpy()


class TrialVideoRecorder:
  """Streams the first ``count`` trials (seed 0) of a condition to MP4 files named
  ``{condition}_s{seed}_t{trial}_{outcome}.mp4``."""

  def __init__(self, directory: Path, condition: str, count: int, env) -> None:
    self.directory = directory
    self.condition = condition
    self.count = count
    self.fps = round(1.0 / env.step_dt)
    self._writers: dict[int, tuple[object, Path]] = {}
    directory.mkdir(parents=True, exist_ok=True)

  def _wanted(self, acc) -> bool:
    return acc is not None and acc.seed == 0 and acc.trial < self.count

  def capture(self, env, obs, slots) -> None:
    del obs
    if not any(self._wanted(acc) for acc in slots):
      return
    rgb = chase_rgb(env)
    depth = depth_frames(env).cpu().numpy()
    for i, acc in enumerate(slots):
      if not self._wanted(acc):
        continue
      if i not in self._writers:
        partial = (
          self.directory / f"{self.condition}_s{acc.seed}_t{acc.trial}.partial.mp4"
        )
        self._writers[i] = (
          imageio.get_writer(partial, fps=self.fps, macro_block_size=8),
          partial,
        )
      self._writers[i][0].append_data(compose(rgb[i], depth[i]))

  def finish(self, env_index: int, acc, outcome: str) -> Path | None:
    if env_index not in self._writers:
      return None
    writer, partial = self._writers.pop(env_index)
    writer.close()
    final = self.directory / f"{acc.condition}_s{acc.seed}_t{acc.trial}_{outcome}.mp4"
    partial.replace(final)
    return final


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
  from dribblelab.eval.policies import BaselinePolicy, describe_policy, load_policy
  from dribblelab.eval.protocol import EvalConfig, build_eval_env, outcome_of, validate
  from dribblelab.tasks.dribble.mdp import metrics
  from dribblelab.tasks.dribble.mdp.scene_sampler import trial_scene, trial_seed
  from dribblelab.tasks.dribble.stages import CONDITIONS
  from dribblelab.train.checkpoints import DribbleError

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
