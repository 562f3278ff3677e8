"""PPO's update in bf16 on the CPU, its output layers kept in fp32 (issue 28).

At 1,024 envs the update is a third of a phase-1 iteration on the 2-core CPU, and
its cost is the MLPs' matrix products; under CPU autocast those run in bf16 on
fp32 weights (the master copy Adam updates stays fp32), about 2.4x faster per
minibatch on this machine (docs/benchmarks.md).

Why the output layers stay fp32: PPO's ratio exp(log pi_new - log pi_old) compares
the update's log-probabilities with the rollout's, which were computed in fp32. On
the shipped actor and 6,144 states, with every layer in bf16 that ratio was off 1
by 7% (standard deviation) before any step, and 1% of the samples fell outside
the 0.2 clip on rounding alone; with the last layer in fp32 the action mean was
off by 0.0015 (against an action std of 0.2), half that noise in the ratio.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager

import torch
from torch import nn

from dribblelab.policy.visual import resolve_precision
from dribblelab.spec import UpdatePrecisionName


def resolve_update_precision(name: UpdatePrecisionName, device: str) -> str:
  """``fp32`` or ``bf16``: what ``name`` means on ``device``, as for the CNN
  (``auto`` is bf16 on a CPU with bf16 matrix units, fp32 elsewhere; CUDA's
  update is not the bottleneck)."""
  return resolve_precision(name, device, "update")


def output_layer(model: nn.Module) -> nn.Module:
  """The last layer of an rsl_rl model's MLP (the action mean or the value)."""
  mlp = getattr(model, "mlp", None)
  if not isinstance(mlp, nn.Sequential) or len(mlp) == 0:
    raise TypeError(
      f"{type(model).__name__} has no rsl_rl MLP (`.mlp`) to keep in fp32"
    )
  return mlp[-1]


@contextmanager
def bf16_except_outputs(models: Sequence[nn.Module]) -> Iterator[None]:
  """CPU autocast to bf16 over the block, except that the output layer of each of
  ``models`` computes in fp32 on fp32 inputs (gradients flow through both). The
  block may hold optimizer steps: every forward casts the weights as they are."""
  handles = []
  stacks: list[ExitStack] = []

  def leave_autocast(module: nn.Module, args: tuple) -> tuple:
    stack = ExitStack()
    stack.enter_context(torch.autocast("cpu", enabled=False))
    stacks.append(stack)
    return tuple(a.float() if torch.is_tensor(a) else a for a in args)

  def back_to_autocast(module: nn.Module, args: tuple, output: torch.Tensor) -> None:
    stacks.pop().close()

  for model in models:
    layer = output_layer(model)
    handles.append(layer.register_forward_pre_hook(leave_autocast))
    handles.append(layer.register_forward_hook(back_to_autocast))
  try:
    # No cache of the bf16 weight copies: autocast's cache lives as long as the
    # block, and the block spans every optimizer step of an update, so a cached
    # copy would run every minibatch on the weights of the first (PPO's ratio and
    # KL then never see the steps, and the adaptive schedule raises the step size
    # without end: measured, stage 0 fell apart within 10 iterations).
    with torch.autocast("cpu", dtype=torch.bfloat16, cache_enabled=False):
      try:
        yield
      finally:
        # A forward that raised between the two hooks: leave its inner context
        # before the outer one, so autocast ends up as it was before the block.
        while stacks:
          stacks.pop().close()
  finally:
    for handle in handles:
      handle.remove()
