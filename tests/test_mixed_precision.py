"""PPO's update in bf16 with the output layers in fp32 (issue 28): what computes in
which precision, that the ratio's rounding stays small, that autocast ends as it
began, and that DaggerPPO's update at bf16 moves the policy as fp32's does."""

from __future__ import annotations

import copy

import pytest
import torch
from test_phase1 import fill_and_update, make_alg, make_models

from dribblelab.train.dagger import DaggerPPO
from dribblelab.train.mixed_precision import (
  bf16_except_outputs,
  output_layer,
  resolve_update_precision,
)


def _dtypes_seen(model: torch.nn.Module, obs) -> list[torch.dtype]:
  """The dtype each Linear of ``model``'s MLP returned on ``obs``, in order."""
  seen: list[torch.dtype] = []
  handles = [
    layer.register_forward_hook(lambda m, a, out: seen.append(out.dtype))
    for layer in model.mlp
    if isinstance(layer, torch.nn.Linear)
  ]
  try:
    model(obs, stochastic_output=True)
  finally:
    for handle in handles:
      handle.remove()
  return seen


def test_hidden_layers_compute_in_bf16_and_the_output_layer_in_fp32():
  obs, actor, critic = make_models(seed=0)
  actor.mlp.insert(0, torch.nn.Linear(actor.mlp[0].in_features, 48))
  actor.mlp.insert(1, torch.nn.ELU())
  actor.mlp[2] = torch.nn.Linear(48, actor.mlp[2].out_features)
  with bf16_except_outputs([actor, critic]):
    assert _dtypes_seen(actor, obs) == [torch.bfloat16, torch.bfloat16, torch.float32]
    assert critic(obs).dtype == torch.float32
    # Autocast is back on after the output layer: a product after it is bf16.
    assert torch.is_autocast_enabled("cpu")
    assert (torch.ones(2, 2) @ torch.ones(2, 2)).dtype == torch.bfloat16
  assert not torch.is_autocast_enabled("cpu")
  assert _dtypes_seen(actor, obs) == [torch.float32] * 3
  assert not output_layer(actor)._forward_pre_hooks  # the hooks are gone


def test_a_step_inside_the_block_is_seen_by_the_next_forward():
  # The update's optimizer steps happen inside the block: a forward after one
  # must compute with the new weights, not a bf16 copy cast before it.
  obs, actor, _ = make_models(seed=0)
  hidden = actor.mlp[0]
  with torch.no_grad(), bf16_except_outputs([actor]):
    before = actor(obs)
    hidden.weight.mul_(2.0)  # what optimizer.step() does: in place
    after = actor(obs)
    hidden.weight.div_(2.0)
    again = actor(obs)
  assert (after - before).abs().max().item() > 0.1
  assert torch.equal(again, before)


def test_the_output_layer_in_fp32_keeps_the_action_mean_near_fp32s():
  obs, actor, _ = make_models(seed=0)
  with torch.no_grad():
    exact = actor(obs)
    with bf16_except_outputs([actor]):
      mixed = actor(obs)
    with torch.autocast("cpu", dtype=torch.bfloat16):
      everything_bf16 = actor(obs)
  assert mixed.dtype == torch.float32
  error = (mixed - exact).abs().max().item()
  assert 0.0 < error < 0.02  # rounded, and by little
  assert error < (everything_bf16.float() - exact).abs().max().item()


def test_autocast_ends_off_when_a_forward_raises_inside_the_block():
  obs, actor, _ = make_models(seed=0)
  layer = output_layer(actor)

  def fail(module, args, output):
    raise RuntimeError("boom")

  handle = layer.register_forward_hook(fail)
  with pytest.raises(RuntimeError, match="boom"):
    with bf16_except_outputs([actor]):
      actor(obs)
  handle.remove()
  assert not torch.is_autocast_enabled("cpu")
  assert (torch.ones(2, 2) @ torch.ones(2, 2)).dtype == torch.float32


def test_a_bf16_update_moves_the_policy_as_the_fp32_update_does():
  obs, actor, critic = make_models(seed=0)
  start = copy.deepcopy(actor.state_dict())
  steps = {}
  for name, precision, seed in (
    ("fp32", "fp32", 1),
    ("bf16", "bf16", 1),
    ("fp32, another rollout", "fp32", 2),
  ):
    actor.load_state_dict(start)
    alg = make_alg(
      DaggerPPO,
      copy.deepcopy(actor),
      copy.deepcopy(critic),
      obs,
      update_precision=precision,
    )
    losses = fill_and_update(alg, seed=seed)
    assert all(v == v for v in losses.values())  # no NaN
    after = alg.actor.state_dict()
    steps[name] = torch.cat(
      [(after[k] - start[k]).flatten() for k in start if after[k].is_floating_point()]
    )
    # Adam's master weights stay fp32.
    assert all(p.dtype == torch.float32 for p in alg.actor.parameters())

  def cosine(a: str, b: str) -> float:
    return torch.nn.functional.cosine_similarity(steps[a], steps[b], dim=0).item()

  # Adam's steps are normalised, so rounding flips the sign of the smallest
  # gradients' steps: bf16's step is near fp32's, far nearer than another
  # rollout's step is.
  print(
    {"bf16": cosine("fp32", "bf16"), "other": cosine("fp32", "fp32, another rollout")}
  )
  assert cosine("fp32", "bf16") > 0.85
  assert cosine("fp32", "fp32, another rollout") < cosine("fp32", "bf16") - 0.3


def test_update_precision_names_resolve_and_a_wrong_one_is_refused():
  assert resolve_update_precision("fp32", "cpu") == "fp32"
  assert resolve_update_precision("bf16", "cpu") == "bf16"
  assert resolve_update_precision("auto", "cpu") in ("fp32", "bf16")
  with pytest.raises(ValueError, match="update precision"):
    resolve_update_precision("fp8", "cpu")  # type: ignore[arg-type]
  obs, actor, critic = make_models(seed=0)
  with pytest.raises(ValueError, match="fp32 or bf16"):
    make_alg(DaggerPPO, actor, critic, obs, update_precision="auto")
