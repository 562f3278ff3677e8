"""The trial rollout: one env per trial, trials scheduled onto env slots as they end.

One routine serves evaluation and video alike; what a run keeps (records,
trajectories, frames) is up to the observers it is given. Each trial's scene
comes from a generator seeded by (condition, seed, trial) alone
(:func:`trial_scene`), and a baseline's noise from one seeded the same way, so a
trial plays out the same whichever env runs it and whatever ran there before.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from typing import Protocol

import torch

from dribblelab.eval.policies import BaselinePolicy, EvalPolicy
from dribblelab.eval.records import Outcome
from dribblelab.eval.signals import measure, outcome_of
from dribblelab.eval.trials import TrialAccumulator, accumulate
from dribblelab.sim.env import build_env
from dribblelab.tasks.dribble.env_cfg import make_dribble_env_cfg
from dribblelab.tasks.dribble.mdp import metrics
from dribblelab.tasks.dribble.mdp.scene_sampler import (
  SceneBatch,
  trial_scene,
  trial_seed,
)
from dribblelab.tasks.dribble.stages import CONDITIONS

Slots = Sequence[TrialAccumulator | None]
"""The trial each env runs, or None for an idle env."""


class TrialObserver(Protocol):
  """What watches a rollout: the env after every step, and each trial's end."""

  def capture(self, env, obs, slots: Slots) -> None: ...

  def finish(self, env_index: int, acc: TrialAccumulator, outcome: Outcome) -> None: ...


def build_eval_env(
  condition: str,
  num_envs: int,
  device: str,
  vision: bool,
  video: bool = False,
  sim: str = "auto",
  head_mode: str | None = None,
):
  """The play variant of a condition (no observation noise), with manual resets and
  no reward or metric terms, on physics backend ``sim``; ``head_mode`` as
  :func:`make_dribble_env_cfg`'s."""
  cfg = make_dribble_env_cfg(
    CONDITIONS[condition], vision=vision, play=True, video=video, head_mode=head_mode
  )
  # The step that ends a trial is measured before any reset, and a trial is judged
  # by what the simulator says (eval.signals), never by the training signals.
  return build_env(
    cfg, num_envs, device, sim, seed=0, manual_reset=True, judged_outside=True
  )


class _Schedule:
  """Which trial each env slot runs; ended slots take the next pending trial."""

  def __init__(
    self,
    env,
    policy: EvalPolicy,
    condition: str,
    pending: Sequence[tuple[int, int]],
    trajectories: Collection[tuple[int, int]],
  ) -> None:
    self.env, self.policy, self.condition = env, policy, condition
    self.params = CONDITIONS[condition]
    self.term = env.command_manager.get_term("target")
    self.queue = list(pending)
    self.trajectories = set(trajectories)
    self.slots: list[TrialAccumulator | None] = [None] * env.num_envs

  def running(self) -> bool:
    return any(slot is not None for slot in self.slots)

  def _start(self, seed: int, trial: int) -> TrialAccumulator:
    return TrialAccumulator(
      self.condition,
      seed,
      trial,
      obstacle_present=self.params.obstacle_mode != "absent",
      trajectory=[] if (seed, trial) in self.trajectories else None,
    )

  def assign(self, env_ids: list[int]) -> dict[str, torch.Tensor]:
    """Reset ``env_ids`` into the next pending trials, or leave them idle once
    none is left; returns the observation after the reset."""
    scenes, fill, noise_seeds = [], [], []
    for env_id in env_ids:
      self.slots[env_id] = None
      if self.queue:
        seed, trial = self.queue.pop(0)
        scenes.append(trial_scene(self.params, self.condition, seed, trial))
        noise_seeds.append(trial_seed(f"{self.condition}/noise", seed, trial))
        fill.append(env_id)
        self.slots[env_id] = self._start(seed, trial)
    if fill:
      self.term.set_next_scenes(torch.tensor(fill), SceneBatch.cat(scenes))
      if isinstance(self.policy, BaselinePolicy):
        self.policy.seed_trials(fill, noise_seeds)
    ids = torch.tensor(env_ids, device=self.env.device)
    obs, _ = self.env.reset(env_ids=ids)
    self.policy.reset(ids)
    return obs


def run_trials(
  env,
  policy: EvalPolicy,
  condition: str,
  pending: Sequence[tuple[int, int]],
  observers: Sequence[TrialObserver] = (),
  trajectories: Collection[tuple[int, int]] = (),
  max_steps: int | None = None,
) -> None:
  """Run the pending (seed, trial) pairs of one condition, one env per trial.

  It stops when every trial has ended, or after ``max_steps`` steps: the trials
  still running then never reach the observers' ``finish``. The (seed, trial)
  pairs in ``trajectories`` keep their trajectories.
  """
  schedule = _Schedule(env, policy, condition, pending, trajectories)
  env.reset()
  obs = schedule.assign(list(range(env.num_envs)))
  steps = 0
  while schedule.running() and (max_steps is None or steps < max_steps):
    in_view = metrics.ball_in_view(env) > 0
    truth = obs["privileged"].clone()
    actions = policy.act(obs, in_view)
    estimates = policy.estimates()
    obs, _, terminated, timed_out, _ = env.step(actions.to(env.device))
    steps += 1
    signals = measure(env, truth, in_view)
    for observer in observers:
      observer.capture(env, obs, schedule.slots)
    done = (terminated | timed_out).cpu()
    for i, acc in enumerate(schedule.slots):
      if acc is None:
        continue
      accumulate(acc, signals, i, estimates)
      if bool(done[i]):
        outcome = outcome_of(env, i)
        for observer in observers:
          observer.finish(i, acc, outcome)
    # Manual resets (auto_reset is off): every ended env, running a trial or
    # idling, is reset into the next pending trial or left idle.
    ended = [i for i in range(env.num_envs) if bool(done[i])]
    if ended:
      obs = schedule.assign(ended)
