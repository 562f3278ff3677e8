"""Frames of trials for video: the chase camera with the head depth image inset,
and a recorder that streams evaluation trials to MP4 files.

Rendered by MuJoCo Warp's own renderer, which runs on the CPU too: no GPU, display
or OpenGL needed.
"""

from __future__ import annotations

from collections.abc import Collection
from pathlib import Path
from typing import Any

import imageio.v2 as imageio
import numpy as np
import torch

from dribblelab.tasks.dribble import env_cfg
from dribblelab.tasks.dribble.mdp import observations

INSET_SCALE = 2
"""The 108x192 depth image is shown at half size (54x96) in the top-right corner."""


def depth_frames(env) -> torch.Tensor:
  """Preprocessed head depth [B, 1, H, W] in [0, 1] (as the policy sees it)."""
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
  rgb = env.scene[env_cfg.CHASE_SENSOR].data.rgb
  assert rgb is not None
  return rgb.cpu().numpy()


class TrialVideoRecorder:
  """A rollout observer that streams the chosen (seed, trial) pairs of a
  condition to MP4 files, ``{condition}_s{seed}_t{trial}.partial.mp4`` while they
  run, renamed ``{condition}_s{seed}_t{trial}_{outcome}.mp4`` when they end."""

  def __init__(
    self, directory: Path, condition: str, trials: Collection[tuple[int, int]], env
  ) -> None:
    self.directory = directory
    self.condition = condition
    self.trials = set(trials)
    self.fps = round(1.0 / env.step_dt)
    self._writers: dict[int, tuple[Any, Path, str]] = {}
    self.written: list[Path] = []
    """The finished videos, in the order they were closed."""
    directory.mkdir(parents=True, exist_ok=True)

  def _wanted(self, acc) -> bool:
    return acc is not None and (acc.seed, acc.trial) in self.trials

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
        stem = f"{self.condition}_s{acc.seed}_t{acc.trial}"
        partial = self.directory / f"{stem}.partial.mp4"
        self._writers[i] = (
          imageio.get_writer(partial, fps=self.fps, macro_block_size=8),
          partial,
          stem,
        )
      self._writers[i][0].append_data(compose(rgb[i], depth[i]))

  def finish(self, env_index: int, acc, outcome: str) -> Path | None:
    """Close env ``env_index``'s video, if it has one, and name it by ``outcome``."""
    del acc  # the name was settled when its first frame was written
    if env_index not in self._writers:
      return None
    return self._close(env_index, outcome)

  def close_unfinished(self) -> list[Path]:
    """Close the videos of trials cut off before they ended, as ``unfinished``."""
    return [self._close(i, "unfinished") for i in list(self._writers)]

  def _close(self, env_index: int, outcome: str) -> Path:
    writer, partial, stem = self._writers.pop(env_index)
    writer.close()
    final = self.directory / f"{stem}_{outcome}.mp4"
    partial.replace(final)
    self.written.append(final)
    return final
