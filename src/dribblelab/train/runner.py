"""The phase-1 runner: mjlab's rsl_rl runner with our checkpoint format."""

from __future__ import annotations

import contextlib
import datetime
import statistics
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mjlab.rl.runner import MjlabOnPolicyRunner

from dribblelab.checkpoints import META_KEY, atomic_save
from dribblelab.console import LOG_NAME, PROGRESS_EVERY
from dribblelab.sim.env import backend_of
from dribblelab.sim.mujoco_c import on_all_cores
from dribblelab.spec import ENDS_PREFIX, TERMINATION_PREFIX


def _quietly(logger, log_path: Path) -> Callable[..., None]:
  """rsl_rl's ``Logger.log`` with its console block sent to ``log_path``, and one
  line on the console every :data:`PROGRESS_EVERY` iterations instead."""
  log = logger.log

  def log_quietly(**kwargs) -> None:
    with log_path.open("a") as file, contextlib.redirect_stdout(file):
      log(**kwargs)
    it, start_it, total_it = kwargs["it"], kwargs["start_it"], kwargs["total_it"]
    done = it + 1 - start_it
    if done > 1 and (it + 1) % PROGRESS_EVERY and it + 1 < total_it:
      return
    eta = logger.tot_time / done * (total_it - start_it - done)
    line = f"[dribble] iteration {it + 1}/{total_it}"
    if logger.rewbuffer:
      line += f", mean reward {statistics.mean(logger.rewbuffer):.2f}"
      line += f", episode length {statistics.mean(logger.lenbuffer):.0f}"
    print(f"{line}, ETA {datetime.timedelta(seconds=int(eta))}", flush=True)

  return log_quietly


def count_episode_ends(logger) -> None:
  """Make ``logger`` also write ``Episode_Ends/<term>``, the iteration's summed
  termination counts (mjlab reports each step's count in ``extras["log"]``)."""
  process_env_step, log = logger.process_env_step, logger.log
  counts: dict[str, float] = {}

  def process_and_count(rewards, dones, extras, *args, **kwargs):
    for key, value in extras.get("log", {}).items():
      if key.startswith(TERMINATION_PREFIX):
        counts[key] = counts.get(key, 0.0) + float(value)
    return process_env_step(rewards, dones, extras, *args, **kwargs)

  def log_with_counts(**kwargs) -> None:
    if logger.writer is not None:
      for key, count in counts.items():
        name = ENDS_PREFIX + key.removeprefix(TERMINATION_PREFIX)
        logger.writer.add_scalar(name, count, kwargs["it"])
    counts.clear()
    log(**kwargs)

  logger.process_env_step = process_and_count
  logger.log = log_with_counts


class DribbleRunner(MjlabOnPolicyRunner):
  """Adds our metadata to every checkpoint and writes them atomically.

  The metadata (stage, task, iteration budget, configuration, whether the stage
  finished) lets ``--resume``, the curriculum and evaluation read a checkpoint
  without guessing where it came from. Unless ``verbose``, the console gets one
  line per :data:`PROGRESS_EVERY` iterations and LOG_DIR/train.log the rest.
  """

  def __init__(
    self,
    env,
    train_cfg: dict,
    log_dir: str | None = None,
    device: str = "cpu",
    meta: dict[str, Any] | None = None,
    verbose: bool = True,
  ) -> None:
    super().__init__(env, train_cfg, log_dir, device)
    self.meta = dict(meta or {})
    # Samples and seconds of the checkpoints this run resumed from, so that the
    # totals a checkpoint records cover the whole stage, not just the last piece.
    self._prior_samples = 0
    self._prior_seconds = 0.0
    self._timed_from: int | None = None
    count_episode_ends(self.logger)
    if not verbose and log_dir is not None:
      self.logger.log = _quietly(self.logger, Path(log_dir) / LOG_NAME)
    if backend_of(env) == "mujoco":
      # Measured once on two loaded cores: 2.2 s per 6,144-sample update on one
      # thread, 1.4-1.9 s on both.
      self.alg.update = on_all_cores(self.alg.update)

  def save(self, path: str, infos: dict | None = None, finished: bool = False) -> None:
    saved = self.alg.save()
    saved["iter"] = self.current_learning_iteration
    meta = {
      **self.meta,
      "iteration": self.current_learning_iteration,
      "finished": finished,
      "samples": self._prior_samples + self.logger.tot_timesteps,
      "train_seconds": round(self._prior_seconds + self.logger.tot_time, 1),
    }
    if self._timed_from is not None:
      meta["timed_from_iteration"] = self._timed_from
    saved["infos"] = {
      **(infos or {}),
      "env_state": {"common_step_counter": self.env.unwrapped.common_step_counter},
      META_KEY: meta,
    }
    atomic_save(saved, Path(path))

  def load_state(self, data: dict[str, Any]) -> None:
    """Restore weights, optimizer and counters from a checkpoint dict, then start
    at the iteration after the one it saved."""
    self.alg.load(data, load_cfg=None, strict=True)
    self.current_learning_iteration = int(data["iter"]) + 1
    if hasattr(self.alg, "iteration"):
      # The algorithm's own count of this stage's updates (DAgger's warm-up).
      self.alg.iteration = self.current_learning_iteration
    self._carry_totals(data)
    env_state = (data.get("infos") or {}).get("env_state")
    if env_state:
      self.env.unwrapped.common_step_counter = env_state["common_step_counter"]

  def _carry_totals(self, data: dict[str, Any]) -> None:
    """Take over the resumed checkpoint's sample and time totals. A checkpoint
    written before these were recorded gives its samples from its iteration count
    and the env count and rollout length it was trained with, and no time: the
    seconds then count from its iteration on, and the checkpoint says so."""
    prior = (data.get("infos") or {}).get(META_KEY) or {}
    if "samples" in prior:
      self._prior_samples = int(prior["samples"])
      self._prior_seconds = float(prior.get("train_seconds", 0.0))
      self._timed_from = prior.get("timed_from_iteration")
      return
    trained = prior.get("config") or {}
    num_envs = trained.get("num_envs", self.env.num_envs)
    steps = trained.get("num_steps_per_env", self.cfg["num_steps_per_env"])
    self._prior_samples = self.current_learning_iteration * num_envs * steps
    self._timed_from = self.current_learning_iteration
