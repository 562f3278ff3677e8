"""The moving average of the visual module's weights (--module-ema-decay)."""

from __future__ import annotations

import pytest
import torch

from dribblelab.checkpoints import DribbleError
from dribblelab.configs import DistillConfig
from dribblelab.policy.visual import VisualAdaptationModule
from dribblelab.train.distill import distill
from dribblelab.train.module_average import ModuleAverage, require_decay


def _set_all(module: torch.nn.Module, value: float) -> None:
  with torch.no_grad():
    for parameter in module.parameters():
      parameter.fill_(value)


def test_the_average_copies_the_first_iteration_then_moves_by_one_minus_decay():
  module = VisualAdaptationModule()
  average = ModuleAverage(module, decay=0.75)
  for value in (4.0, 8.0, 0.0):
    _set_all(module, value)
    average.update(module)
  # 4 copied; then 0.75 * 4 + 0.25 * 8 = 5; then 0.75 * 5 + 0.25 * 0 = 3.75.
  for parameter in average.module.parameters():
    assert torch.allclose(parameter, torch.full_like(parameter, 3.75))
  assert average.iterations == 3
  _set_all(module, 1.0)
  assert average.distance(module) == pytest.approx(2.75)  # |3.75 - 1| / |1|
  for parameter in module.parameters():  # the trained module is left as it was
    assert torch.equal(parameter, torch.ones_like(parameter))


def test_the_average_takes_the_ego_motion_statistics_as_they_are():
  """The normaliser's statistics describe the inputs: copied, not averaged (an
  average of a count is no count)."""
  module = VisualAdaptationModule(ego_motion=True).train()
  average = ModuleAverage(module, decay=0.9)
  average.update(module)
  module.learn_ego_motion_statistics(torch.randn(64, 73) * 3 + 2)
  average.update(module)
  ours, theirs = average.module.ego_normalizer, module.ego_normalizer
  assert int(ours.count) == int(theirs.count) == 64
  assert torch.equal(ours._mean, theirs._mean) and torch.equal(ours._std, theirs._std)


def test_a_restored_average_goes_on_averaging_instead_of_copying():
  module = VisualAdaptationModule()
  _set_all(module, 2.0)
  average = ModuleAverage(module, decay=0.5)
  average.restore(module.state_dict(), iterations=7)
  _set_all(module, 6.0)
  average.update(module)
  for parameter in average.module.parameters():
    assert torch.allclose(parameter, torch.full_like(parameter, 4.0))
  assert average.iterations == 8


@pytest.mark.parametrize("decay", [1.0, 1.5, -0.1])
def test_a_decay_that_freezes_or_leaves_the_range_is_refused(decay, tmp_path):
  with pytest.raises(DribbleError, match="--module-ema-decay"):
    require_decay(decay)
  with pytest.raises(DribbleError, match="--module-ema-decay"):
    distill(
      DistillConfig(
        checkpoint=tmp_path / "stage3.pt",
        out_dir=tmp_path / "phase2",
        device="cpu",
        module_ema_decay=decay,
      )
    )
  assert not (tmp_path / "phase2").exists()
