"""Every preset of training, phase 1 and phase 2, in one table: a preset name
(``--preset``) sizes both phases, and the pipeline passes one name to both."""

from __future__ import annotations

from dataclasses import dataclass

STAGE_IDS = (0, 1, 2, 3)
WALK = "walk"
"""The optional locomotion stage before stage 0 (task Dribble-T1-Walk)."""
ROBUST = "robust"
"""Stage 3 fine-tuned for the visual module's errors (task Dribble-T1-Robust), with
the privileged encoder frozen: the latent a phase-2 module learned from stage 3 is
still the one the fine-tuned actor reads. Our addition, not the paper's."""
ROBUST_BUDGET = 400
"""Iterations of the robust fine-tune, or stage 3's budget where that is smaller
(the smoke preset's 2); at the cpu preset the 400 took 1.4 training hours."""


@dataclass(frozen=True)
class Preset:
  num_envs: int
  iterations: tuple[int, int, int, int]
  """Iteration budget of stages 0, 1, 2, 3."""
  num_steps_per_env: int
  save_interval: int
  walk_iterations: int
  """Iteration budget of the walking stage."""
  entropy_coef: float = 0.01
  """PPO's entropy bonus (rsl_rl's and mjlab's 0.01 by default)."""

  def budget(self, stage: int | str) -> int:
    if stage == WALK:
      return self.walk_iterations
    if stage == ROBUST:
      return min(ROBUST_BUDGET, self.iterations[3])
    return self.iterations[int(stage)]


PHASE1_PRESETS: dict[str, Preset] = {
  # CPU: a few envs, two iterations per stage; the whole curriculum in minutes.
  "smoke": Preset(
    num_envs=4,
    iterations=(2, 2, 2, 2),
    num_steps_per_env=16,
    save_interval=1,
    walk_iterations=2,
  ),
  # Two CPU cores on MuJoCo C: 1,024 envs x 24 steps = 24,576 samples per
  # iteration, about 8 s each; a checkpoint every 25 iterations, so an abrupt stop
  # loses a few minutes. A tenth of the usual entropy bonus: at 0.01 the bonus was
  # the one steady gradient on the action std, which rose from 0.51 to 0.65 over
  # the walk's first 1,350 iterations while half the episodes ended in a fall.
  # See docs/training.md for the measurements behind both.
  "cpu": Preset(
    num_envs=1024,
    iterations=(3000, 1000, 1000, 1500),
    num_steps_per_env=24,
    save_interval=25,
    walk_iterations=3000,
    entropy_coef=0.001,
  ),
  # One GPU: 4096 envs x 24 steps = 98k samples per iteration (see docs/training.md
  # for why these budgets).
  "paper": Preset(
    num_envs=4096,
    iterations=(4000, 1500, 2000, 3000),
    num_steps_per_env=24,
    save_interval=100,
    walk_iterations=1500,
  ),
}


@dataclass(frozen=True)
class DistillPreset:
  num_envs: int
  iterations: int
  num_steps_per_env: int
  seq_len: int
  save_interval: int
  teacher_mix: float
  """Share of episodes that act on the teacher's latent at the start."""
  teacher_hold_iterations: int
  """Iterations during which that share stays at ``teacher_mix``."""
  teacher_mix_iterations: int
  """Iterations after the hold over which the share falls to 0."""
  num_mini_batches: int
  """Env groups per TBPTT window, one optimizer step each."""


PHASE2_PRESETS: dict[str, DistillPreset] = {
  "smoke": DistillPreset(
    num_envs=4,
    iterations=3,
    num_steps_per_env=16,
    seq_len=8,
    save_interval=1,
    teacher_mix=0.5,
    teacher_hold_iterations=0,
    teacher_mix_iterations=200,
    num_mini_batches=1,
  ),
  # 256 envs x 32 frames = 8,192 frames per iteration, 31-40 s on the 2-core
  # machine (measured in the project's run, docs/training.md): 400 iterations are
  # 3.3 M frames in about 4 hours, a checkpoint every 5 iterations is one every
  # 3 minutes. 8 groups of 32 envs: 8 optimizer steps of 1,024 frames each.
  # The teacher drives every episode for the first 60 iterations, then its share
  # falls to 0 over the next 100: with the student driving half the episodes from
  # the start, the student left the teacher's states within seconds and the
  # latent loss rose to the latent's own spread (5.6); driven by the teacher,
  # the ball-position error fell from 0.73 to 0.23 m in 11 iterations
  # (docs/training.md, phase 2 on the CPU).
  "cpu": DistillPreset(
    num_envs=256,
    iterations=400,
    num_steps_per_env=32,
    seq_len=32,
    save_interval=5,
    teacher_mix=1.0,
    teacher_hold_iterations=60,
    teacher_mix_iterations=100,
    num_mini_batches=8,
  ),
  # 1024 envs x 32 frames of 108x192 float32 = 2.7 GB of depth per rollout; 8
  # optimizer steps of 128 envs' windows per iteration.
  "paper": DistillPreset(
    num_envs=1024,
    iterations=2000,
    num_steps_per_env=32,
    seq_len=32,
    save_interval=100,
    teacher_mix=0.5,
    teacher_hold_iterations=0,
    teacher_mix_iterations=200,
    num_mini_batches=8,
  ),
}


@dataclass(frozen=True)
class PresetPair:
  """What one preset name means for each phase."""

  phase1: Preset
  phase2: DistillPreset


PRESETS: dict[str, PresetPair] = {
  name: PresetPair(PHASE1_PRESETS[name], PHASE2_PRESETS[name])
  for name in PHASE1_PRESETS
}
"""The one table: every preset, both phases."""
assert set(PHASE1_PRESETS) == set(PHASE2_PRESETS), "a preset sizes both phases"
