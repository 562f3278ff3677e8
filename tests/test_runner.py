"""Checkpoint totals across resumes: samples and training seconds of a stage."""

from __future__ import annotations

from types import SimpleNamespace

from dribblelab.train.checkpoints import META_KEY
from dribblelab.train.runner import DribbleRunner


def _runner() -> DribbleRunner:
  # Only the attributes the totals read: building a real runner needs an env.
  runner = DribbleRunner.__new__(DribbleRunner)
  runner.env = SimpleNamespace(num_envs=256)
  runner.cfg = {"num_steps_per_env": 24}
  runner._prior_samples, runner._prior_seconds, runner._timed_from = 0, 0.0, None
  return runner


def test_totals_carry_over_from_a_checkpoint_that_records_them() -> None:
  runner = _runner()
  runner.current_learning_iteration = 51
  meta = {"samples": 313_344, "train_seconds": 250.5, "timed_from_iteration": 26}
  runner._carry_totals({"infos": {META_KEY: meta}})
  assert (runner._prior_samples, runner._prior_seconds) == (313_344, 250.5)
  assert runner._timed_from == 26


def test_an_older_checkpoint_gives_samples_by_iteration_and_no_time() -> None:
  runner = _runner()
  runner.current_learning_iteration = 626  # resumed from model_625.pt
  runner._carry_totals({"infos": {META_KEY: {"iteration": 625}}})
  assert runner._prior_samples == 626 * 256 * 24
  assert (runner._prior_seconds, runner._timed_from) == (0.0, 626)


def test_an_older_checkpoint_counts_samples_at_its_own_env_count() -> None:
  runner = _runner()  # resumed at 256 envs
  runner.current_learning_iteration = 1201
  meta = {"iteration": 1200, "config": {"num_envs": 64, "num_steps_per_env": 48}}
  runner._carry_totals({"infos": {META_KEY: meta}})
  assert runner._prior_samples == 1201 * 64 * 48
