"""Checkpoint totals across resumes: samples and training seconds of a stage."""

from __future__ import annotations

from types import SimpleNamespace

from dribblelab.checkpoints import META_KEY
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


def test_episode_ends_are_counted_per_iteration() -> None:
  from dribblelab.train.runner import count_episode_ends

  written: list[tuple[str, float, int]] = []
  steps_seen: list[dict] = []
  logged: list[int] = []
  logger = SimpleNamespace(
    writer=SimpleNamespace(add_scalar=lambda k, v, it: written.append((k, v, it))),
    process_env_step=lambda rewards, dones, extras: steps_seen.append(extras),
    log=lambda **kwargs: logged.append(kwargs["it"]),
  )
  count_episode_ends(logger)
  # mjlab's per-step counts; a step where no episode ended logs nothing.
  for log in (
    {"Episode_Termination/fall": 2, "Episode_Termination/time_out": 0},
    {},
    {"Episode_Termination/fall": 1, "Episode_Termination/time_out": 5, "Other": 9},
  ):
    logger.process_env_step(None, None, {"log": log})
  logger.log(it=7)
  # rsl_rl's own mean over the two steps with ends would read fall 1.5.
  assert sorted(written) == [
    ("Episode_Ends/fall", 3.0, 7),
    ("Episode_Ends/time_out", 5.0, 7),
  ]
  assert len(steps_seen) == 3 and logged == [7]  # rsl_rl's own logging goes on
  # The next iteration counts from zero.
  logger.process_env_step(None, None, {"log": {"Episode_Termination/fall": 1}})
  logger.log(it=8)
  assert written[-1] == ("Episode_Ends/fall", 1.0, 8)
