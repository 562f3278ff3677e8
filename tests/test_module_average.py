"""The moving average of the visual module's weights (--module-ema-decay)."""

from __future__ import annotations

import pytest
import torch

from dribblelab.checkpoints import TRAINING_VISUAL_KEY, DribbleError
from dribblelab.configs import DistillConfig
from dribblelab.policy.visual import VisualAdaptationModule, with_ego_motion
from dribblelab.train.distill import (
  _average_decay,
  _load_training_weights,
  _module_average,
  _ModuleSeed,
  distill,
)
from dribblelab.train.module_average import DEFAULT_DECAY, ModuleAverage, require_decay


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
  module, saved = VisualAdaptationModule(), VisualAdaptationModule()
  _set_all(module, 9.0)
  _set_all(saved, 2.0)
  average = ModuleAverage(module, decay=0.5)
  average.restore(saved.state_dict(), iterations=7)
  _set_all(module, 6.0)
  average.update(module)
  for parameter in average.module.parameters():  # 0.5 * 2 + 0.5 * 6
    assert torch.allclose(parameter, torch.full_like(parameter, 4.0))
  assert average.iterations == 8


def _checkpoint(average: float | None, raw: float, ego_motion: bool = False) -> dict:
  """A phase-2 checkpoint's contents: the module's weights all ``raw``, and with
  ``average`` those of an average of 5 iterations beside them."""
  module = VisualAdaptationModule(ego_motion=ego_motion)
  _set_all(module, raw)
  data = {
    "visual_state_dict": module.state_dict(),
    "infos": {"dribblelab": {"config": {"module_ego_motion": ego_motion}}},
  }
  if average is not None:
    meta = data["infos"]["dribblelab"]
    meta["config"]["module_ema_decay"] = 0.9
    meta["module_average"] = {"decay": 0.9, "iterations": 5}
    data[TRAINING_VISUAL_KEY] = data["visual_state_dict"]
    averaged = VisualAdaptationModule(ego_motion=ego_motion)
    _set_all(averaged, average)
    data["visual_state_dict"] = averaged.state_dict()
  return data


def _seed(option: str, data: dict, tmp_path) -> _ModuleSeed:
  return _ModuleSeed(option, tmp_path / "model_9.pt", data, option != "--warm-start")


def _all_equal(module: torch.nn.Module, value: float) -> bool:
  return all(torch.all(p == value) for p in module.parameters())


def test_a_continued_run_averages_on_from_its_checkpoints_average(tmp_path):
  """--init-visual or --resume of an averaged run: training from the raw weights,
  the average from the saved one and its count; of a run without one: the average
  starts at the module it continues; a warm start starts its own."""
  data = _checkpoint(average=3.0, raw=7.0)
  visual = VisualAdaptationModule()
  _load_training_weights(visual, _seed("--init-visual", data, tmp_path))
  assert _all_equal(visual, 7.0)
  average = _module_average(
    0.5, visual, _seed("--init-visual", data, tmp_path), False, "cpu"
  )
  assert average is not None and average.iterations == 5
  assert _all_equal(average.module, 3.0)

  plain = _seed("--init-visual", _checkpoint(average=None, raw=7.0), tmp_path)
  started = _module_average(0.5, visual, plain, False, "cpu")
  assert started is not None and started.iterations == 1
  _set_all(visual, 1.0)
  started.update(visual)  # averages from the continued module, not a copy
  assert _all_equal(started.module, 4.0)

  warm = _module_average(
    0.5, visual, _seed("--warm-start", data, tmp_path), False, "cpu"
  )
  assert warm is not None and warm.iterations == 0
  assert _module_average(0.0, visual, plain, False, "cpu") is None


def test_a_widened_module_keeps_its_checkpoints_average_widened(tmp_path):
  seed = _seed("--init-visual", _checkpoint(average=3.0, raw=7.0), tmp_path)
  visual = with_ego_motion(VisualAdaptationModule())
  average = _module_average(0.5, visual, seed, True, "cpu")
  assert average is not None and average.iterations == 5
  weight_ih = average.module.gru.weight_ih
  columns = seed.data["visual_state_dict"]["gru.weight_ih"].shape[1]
  assert torch.all(weight_ih[:, :columns] == 3.0)
  assert torch.all(weight_ih[:, columns:] == 0.0)  # the new inputs start unread


def test_a_resumed_run_keeps_its_own_average(tmp_path):
  averaged = _seed("--resume", _checkpoint(average=3.0, raw=7.0), tmp_path)
  raw = _seed("--resume", _checkpoint(average=None, raw=7.0), tmp_path)
  assert _average_decay(DistillConfig(), averaged) == 0.9
  assert _average_decay(DistillConfig(module_ema_decay=0.9), averaged) == 0.9
  assert _average_decay(DistillConfig(), raw) == 0.0
  with pytest.raises(
    DribbleError, match=r"hold an average .* 0.9\), not --module-ema-decay 0.5"
  ):
    _average_decay(DistillConfig(module_ema_decay=0.5), averaged)
  with pytest.raises(DribbleError, match="hold the raw module"):
    _average_decay(DistillConfig(module_ema_decay=0.95), raw)
  # A new run, from a checkpoint or not, takes the decay it is given, else 0.95.
  continued = _seed("--init-visual", averaged.data, tmp_path)
  assert _average_decay(DistillConfig(), continued) == DEFAULT_DECAY == 0.95
  assert _average_decay(DistillConfig(module_ema_decay=0.5), continued) == 0.5
  assert _average_decay(DistillConfig(), None) == 0.95
  assert _average_decay(DistillConfig(module_ema_decay=0.0), None) == 0.0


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
