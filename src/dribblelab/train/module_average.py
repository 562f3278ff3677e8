"""An exponential moving average of the visual module's weights over phase 2's
iterations (ours, issue 25): the module that checkpoints, evaluation and export use
unless ``--module-ema-decay 0`` asks for the raw weights.

Why: 20 iterations apart, two checkpoints of one phase-2 run scored 57% and 79% on
the same 100 static-blocker scenes (docs/training.md, sessions 25-26), so the last
checkpoint of a run stood for nothing but itself. The average of the weights over
the last ~1 / (1 - decay) iterations changes slowly, while training goes on from
the raw weights, which a checkpoint keeps beside it for ``--resume``.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from dribblelab.checkpoints import DribbleError

DEFAULT_DECAY = 0.95
"""Phase 2's decay unless told otherwise: about the last 20 iterations. Chosen by
rule E of session 27 on development seeds 100-109 (docs/training.md): four
checkpoints of one run scored 87 / 85 / 83 / 81% static with it, 57 / 79 / 80 /
65% without."""
AVERAGE_META_KEY = "module_average"
"""Checkpoint metadata: the decay and how many iterations the average holds."""


def require_decay(decay: float) -> None:
  """A decay the average can use: 0 (off) up to, not including, 1 (frozen)."""
  if not 0.0 <= decay < 1.0:
    raise DribbleError(
      f"--module-ema-decay {decay}: give 0 (no average) or a value below 1, "
      "for example 0.95 (about the last 20 iterations)."
    )


class ModuleAverage:
  """torch's ``AveragedModel`` with an EMA update, once per iteration. Buffers (the
  ego-motion normaliser's statistics) are copied from the trained module, not
  averaged: they describe the inputs, and an average of a count is not a count."""

  def __init__(self, module: nn.Module, decay: float) -> None:
    self.decay = decay
    self.averaged = AveragedModel(
      module, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=False
    )

  @property
  def module(self) -> nn.Module:
    """The averaged module (a copy; training never moves it)."""
    return self.averaged.module

  @property
  def iterations(self) -> int:
    """Updates folded in so far (the first one copies the weights)."""
    return int(self.averaged.n_averaged)

  @torch.no_grad()
  def update(self, trained: nn.Module) -> None:
    """Fold in ``trained``'s weights after an iteration's updates."""
    self.averaged.update_parameters(trained)
    for mine, theirs in zip(self.module.buffers(), trained.buffers(), strict=True):
      mine.copy_(theirs)

  @torch.no_grad()
  def distance(self, trained: nn.Module) -> float:
    """|average - trained| / |trained| over all weights: how far behind the
    training weights the average sits."""
    mine = torch.cat([p.flatten() for p in self.module.parameters()])
    theirs = torch.cat([p.flatten() for p in trained.parameters()])
    return float((mine - theirs).norm() / theirs.norm())

  def meta(self) -> dict[str, Any]:
    return {"decay": self.decay, "iterations": self.iterations}

  def restore(self, state: dict[str, torch.Tensor], iterations: int) -> None:
    """Continue an average a checkpoint saved (its ``visual_state_dict``) that
    holds ``iterations`` updates."""
    self.module.load_state_dict(state)
    self.averaged.n_averaged.fill_(iterations)
