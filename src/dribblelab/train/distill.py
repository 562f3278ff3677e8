"""Phase 2's runner: train the visual adaptation module to reproduce the
privileged latent (the update rule is :mod:`dribblelab.train.distill_algorithm`).

The stage-3 actor and its privileged encoder are loaded and frozen. Rollouts run
the actor on the student's latent (on-policy for the student, as RMA does), with
the teacher's latent mixed in early: each episode acts on z_priv throughout with
probability ``teacher_mix``, held for ``teacher_hold_iterations`` and then
annealed linearly to 0 over ``teacher_mix_iterations``, drawn when the episode
starts, so the latent an episode acts on never switches source. The student acts,
and the head is aimed, as evaluation runs them (``--out-of-view``): from the
student's own ball estimate, and with the default ``ground-truth`` from the true
ball while it is out of view, whichever latent the actor acts on. The scenes
mix no obstacle, a static blocker and an attacker
(:data:`~dribblelab.tasks.dribble.stages.DEPTH_SCENE`). This module steps the
env, keeps the rollout, logs and saves checkpoints.
"""

from __future__ import annotations

import datetime
import json
import math
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TypeVar

import torch
from tensordict import TensorDict
from torch.utils.tensorboard import SummaryWriter

from dribblelab.checkpoints import (
  TRAINING_VISUAL_KEY,
  DribbleError,
  atomic_save,
  checkpoint_meta,
  final_checkpoint,
  load_checkpoint,
  resume_point,
)
from dribblelab.configs import DistillConfig, require_out_of_view
from dribblelab.console import LOG_NAME, PROGRESS_EVERY, append_log, captured_stdout
from dribblelab.device import resolve_device
from dribblelab.errors import require_positive
from dribblelab.files import atomic_write_text
from dribblelab.policy.build import (
  actor_from_checkpoint,
  cnn_activation_of,
  ego_motion_of,
  load_visual,
  module_fits_encoder,
  read_phase2_checkpoint,
)
from dribblelab.policy.visual import (
  VisualAdaptationModule,
  resolve_cnn_compute,
  with_ego_motion,
)
from dribblelab.robots import t1
from dribblelab.sim import resolve_backend
from dribblelab.sim.mujoco_c import on_all_cores
from dribblelab.spec import (
  CONTROL_DT_S,
  ENDS_PREFIX,
  STUDENT_ENDS_PREFIX,
  TERMINATIONS,
  CnnActivation,
)
from dribblelab.tasks.dribble.env_cfg import (
  HEAD_GROUP,
  VISIBILITY_GROUP,
  require_depth_stride,
)
from dribblelab.tasks.dribble.stages import DEPTH_TASK_ID
from dribblelab.train import data_parallel
from dribblelab.train.distill_algorithm import Frames, LatentDistillation
from dribblelab.train.module_average import (
  AVERAGE_META_KEY,
  DEFAULT_DECAY,
  ModuleAverage,
  require_decay,
)
from dribblelab.train.phase1 import (
  build_vec_env,
  inherited_learning_rate,
  resolve_preset,
)
from dribblelab.train.presets import PHASE2_PRESETS as DISTILL_PRESETS
from dribblelab.train.presets import DistillPreset

PHASE2_DIR = "phase2"
LEARNING_RATE = 5.0e-4
"""Adam's step size for a fresh phase 2."""
T = TypeVar("T")


def teacher_mix_at(budget: DistillPreset, iteration: int) -> float:
  """The probability that an episode starting at ``iteration`` acts on the
  teacher's latent: the budget's ``teacher_mix`` for its first
  ``teacher_hold_iterations``, then falling linearly to 0 over
  ``teacher_mix_iterations``."""
  annealed = iteration - budget.teacher_hold_iterations
  if annealed < 0:
    return budget.teacher_mix
  span = budget.teacher_mix_iterations
  if span <= 0:
    return 0.0
  return max(0.0, budget.teacher_mix * (1.0 - annealed / span))


def _given(value: T | None, preset_value: T) -> T:
  """The option where given, 0 included (the teacher's schedule may be 0), else
  the preset's value."""
  return preset_value if value is None else value


def resolve_budget(cfg: DistillConfig, device: str) -> DistillPreset:
  """The preset for ``device`` with the config's own numbers put over it."""
  preset_name = resolve_preset(cfg.preset, device)
  if preset_name not in DISTILL_PRESETS:
    raise DribbleError(
      f"phase 2 has no --preset {preset_name}: choose "
      f"{' or '.join(DISTILL_PRESETS)} (and --num-envs, --iterations to scale it)."
    )
  preset = DISTILL_PRESETS[preset_name]
  if cfg.teacher_mix is not None and not 0.0 <= cfg.teacher_mix <= 1.0:
    raise DribbleError(
      f"--teacher-mix is a probability: give a value in [0, 1], got {cfg.teacher_mix}."
    )
  for name in ("teacher_hold_iterations", "teacher_mix_iterations"):
    value = getattr(cfg, name)
    if value is not None and value < 0:
      raise DribbleError(f"--{name.replace('_', '-')} must be 0 or more, got {value}.")
  steps = cfg.num_steps_per_env or preset.num_steps_per_env
  seq_len = cfg.seq_len or min(preset.seq_len, steps)
  if steps % seq_len:
    raise DribbleError(f"--seq-len {seq_len} must divide --num-steps-per-env {steps}.")
  num_envs = cfg.num_envs or preset.num_envs
  return DistillPreset(
    num_envs=num_envs,
    iterations=cfg.iterations or preset.iterations,
    num_steps_per_env=steps,
    seq_len=seq_len,
    save_interval=cfg.save_interval or preset.save_interval,
    teacher_mix=_given(cfg.teacher_mix, preset.teacher_mix),
    teacher_hold_iterations=_given(
      cfg.teacher_hold_iterations, preset.teacher_hold_iterations
    ),
    teacher_mix_iterations=_given(
      cfg.teacher_mix_iterations, preset.teacher_mix_iterations
    ),
    num_mini_batches=min(cfg.num_mini_batches or preset.num_mini_batches, num_envs),
  )


def _teacher(cfg: DistillConfig) -> tuple[Path, dict[str, Any]]:
  """The stage-3 checkpoint to distil and its contents."""
  source = cfg.checkpoint or final_checkpoint(cfg.run_dir, 3)  # type: ignore[arg-type]
  teacher_data = load_checkpoint(source, "stage-3 checkpoint")
  if "visual_state_dict" in teacher_data:
    raise DribbleError(
      f"'{source}' is already a distilled policy; pass the stage-3 checkpoint."
    )
  return source, teacher_data


def _resume(
  cfg: DistillConfig, out_dir: Path
) -> tuple[Path | None, dict[str, Any] | None]:
  """The phase-2 checkpoint to resume from and its contents, if any."""
  resume_from = resume_point(out_dir, cfg.resume, cfg.overwrite, "phase 2")
  if resume_from is None:
    return None, None
  resume_data = load_checkpoint(resume_from, "phase-2 checkpoint")
  if "visual_state_dict" not in resume_data:
    raise DribbleError(f"'{resume_from}' is not a phase-2 checkpoint; use --overwrite.")
  return resume_from, resume_data


def _init_visual(
  cfg: DistillConfig, teacher_data: dict[str, Any], source: Path
) -> dict[str, Any] | None:
  """The phase-2 checkpoint that --init-visual continues, checked against the actor
  it will now drive."""
  if cfg.init_visual is None:
    return None
  data = read_phase2_checkpoint(cfg.init_visual, "--init-visual")
  # With the encoder as the latent source the actor reads the module's estimate of
  # ball and obstacle through its own encoder, never the module's latent: a module
  # then drives an actor of any encoder, and its estimates do not depend on which.
  if cfg.latent_source != "encoder" and not module_fits_encoder(data, teacher_data):
    raise DribbleError(
      f"--init-visual '{cfg.init_visual}' was trained to produce another encoder's "
      f"latent than the actor of '{source}' reads: pair it only with a fine-tune "
      "whose encoder was frozen (dribble train --stage robust), or with "
      "--latent-source encoder, where the actor's own encoder reads the module's "
      "estimate."
    )
  first = int(data["iter"]) + 1
  if cfg.iterations is not None and cfg.iterations < first:
    raise DribbleError(
      f"--iterations {cfg.iterations} ends before --init-visual's iteration count "
      f"({first}): pass at least {first} (that many adds no training)."
    )
  return data


def _warm_start(cfg: DistillConfig) -> dict[str, Any] | None:
  """The phase-2 checkpoint whose visual module --warm-start-visual starts from."""
  if cfg.warm_start_visual is None:
    return None
  if cfg.init_visual is not None:
    raise DribbleError(
      "--init-visual continues a module and --warm-start-visual starts a fresh one "
      "from its weights: pass one of them."
    )
  return read_phase2_checkpoint(cfg.warm_start_visual, "--warm-start-visual")


@dataclass(frozen=True)
class _ModuleSeed:
  """The checkpoint this run's module starts from."""

  option: str  # the option that named it, for messages
  path: Path
  data: dict[str, Any]
  # --resume and --init-visual carry on its iteration count and Adam's moments;
  # --warm-start-visual takes only its weights into a fresh run.
  continues: bool


def _module_seed(
  cfg: DistillConfig,
  resumed: tuple[Path | None, dict[str, Any] | None],
  init_data: dict[str, Any] | None,
  warm_data: dict[str, Any] | None,
) -> _ModuleSeed | None:
  """The one checkpoint the module starts from: a resumed run's own, else
  --init-visual's, else --warm-start-visual's (those two exclude each other),
  else none."""
  resume_from, resume_data = resumed
  if resume_from is not None and resume_data is not None:
    return _ModuleSeed("--resume", resume_from, resume_data, continues=True)
  if cfg.init_visual is not None and init_data is not None:
    return _ModuleSeed("--init-visual", cfg.init_visual, init_data, continues=True)
  if cfg.warm_start_visual is not None and warm_data is not None:
    return _ModuleSeed(
      "--warm-start-visual", cfg.warm_start_visual, warm_data, continues=False
    )
  return None


def _module_build(
  cfg: DistillConfig, seed: _ModuleSeed | None
) -> tuple[CnnActivation, bool]:
  """How the module this run trains is built, its CNN activation and whether it
  reads ego motion: as the checkpoint it starts from, else as the config says,
  else ELU without ego motion. A checkpoint's weights were trained in its own
  build: another one is refused, not applied, but for one widening: a module
  without ego motion that --init-visual or --warm-start-visual names gains it
  where --module-ego-motion True asks (``with_ego_motion``)."""
  if seed is None:
    return cfg.cnn_activation or "elu", bool(cfg.module_ego_motion)
  trained = (cnn_activation_of(seed.data, seed.path), ego_motion_of(seed.data))
  if _widens(cfg, seed):
    return trained[0], True
  asked = (cfg.cnn_activation, cfg.module_ego_motion)
  for flag, want, have in zip(
    ("--cnn-activation", "--module-ego-motion"), asked, trained, strict=True
  ):
    if want is not None and want != have:
      raise DribbleError(
        f"{seed.option} '{seed.path}' holds a module trained with {flag} {have}, "
        f"not {want}: drop {flag} (it follows the checkpoint) or pass {have}."
      )
  return trained


def _widens(cfg: DistillConfig, seed: _ModuleSeed) -> bool:
  """Whether this run gives ``seed``'s module the ego-motion inputs it lacks: asked
  with --module-ego-motion True, never on --resume (a run keeps its own build)."""
  return (
    cfg.module_ego_motion is True
    and seed.option != "--resume"
    and not ego_motion_of(seed.data)
    and cfg.cnn_activation in (None, cnn_activation_of(seed.data, seed.path))
  )


def distill(cfg: DistillConfig) -> Path:
  """Train phase 2 to its budget; returns RUN/phase2/final.pt."""
  require_positive(
    num_envs=cfg.num_envs,
    iterations=cfg.iterations,
    num_steps_per_env=cfg.num_steps_per_env,
    seq_len=cfg.seq_len,
    num_mini_batches=cfg.num_mini_batches,
    save_interval=cfg.save_interval,
    learning_rate=cfg.learning_rate,
  )
  if cfg.run_dir is None and cfg.checkpoint is None:
    raise DribbleError("give --run-dir RUN (phase 1's run) or --checkpoint STAGE3.pt.")
  require_out_of_view(cfg.out_of_view)
  require_ball_in_image(cfg.head_aim_offset_deg)
  if cfg.module_ema_decay is not None:
    require_decay(cfg.module_ema_decay)
  # Several processes (torchrun): each its own envs, one module, rank 0 writes.
  device = data_parallel.init(resolve_device(cfg.device))
  main = data_parallel.is_main()
  sim = resolve_backend(cfg.sim, device)
  require_depth_stride_on(cfg.depth_stride, sim)
  budget = resolve_budget(cfg, device)
  source, teacher_data = _teacher(cfg)
  out_dir = cfg.out_dir or (cfg.run_dir or source.parent.parent) / PHASE2_DIR
  resume_from, resume_data = _resume(cfg, out_dir)
  # A resumed run continues from its own checkpoint; --init-visual and
  # --warm-start-visual only seed a new one (both are checked either way).
  warm_data = _warm_start(cfg)
  init_data = None if resume_data else _init_visual(cfg, teacher_data, source)
  module_seed = _module_seed(cfg, (resume_from, resume_data), init_data, warm_data)
  activation, ego_motion = _module_build(cfg, module_seed)
  decay = _average_decay(cfg, module_seed)

  seed = cfg.seed + data_parallel.rank()  # each process its own scenes
  torch.manual_seed(seed)
  with captured_stdout(cfg.verbose) as tables:
    vec = build_vec_env(
      DEPTH_TASK_ID,
      budget.num_envs,
      device,
      seed,
      sim=sim,
      depth_stride=cfg.depth_stride,
    )
  env = vec.unwrapped
  try:
    actor = actor_from_checkpoint(teacher_data, env, source)
    for parameter in actor.parameters():
      parameter.requires_grad_(False)
    if module_seed is None:
      visual = VisualAdaptationModule(activation, ego_motion).to(device)
    else:
      visual = load_visual(module_seed.data, module_seed.path, device)
      if module_seed.continues:
        _load_training_weights(visual, module_seed)
    widened = module_seed is not None and _widens(cfg, module_seed)
    if widened:
      visual = with_ego_motion(visual)
      print(
        f"[distill] the module of '{cfg.init_visual or cfg.warm_start_visual}' reads "
        "the robot's own motion from here on: its GRU's weights on those inputs "
        "start at zero, and Adam's moments afresh."
      )
    learning_rate = _learning_rate(cfg, module_seed)
    optimizer = torch.optim.Adam(visual.parameters(), lr=learning_rate)
    start = 0
    if module_seed is not None and module_seed.continues:
      moments = module_seed.data.get("optimizer_state_dict")
      if moments is not None and not widened:
        optimizer.load_state_dict(moments)
      elif moments is None:
        # An inference checkpoint (a shipped policy, or one carried without
        # Adam's moments to keep the repository small) still seeds the module.
        print(
          f"[distill] '{module_seed.path}' holds no optimizer state: Adam's "
          "moments start afresh."
        )
      start = int(module_seed.data["iter"]) + 1
    # Adam's saved state carries the step size it was saved with: the one this
    # run resolved replaces it, or --learning-rate would go unheard.
    for group in optimizer.param_groups:
      group["lr"] = learning_rate
    precision, frames_per_call = resolve_cnn_compute(cfg.cnn_precision, device)
    visual.cnn.set_compute(precision, frames_per_call)
    data_parallel.broadcast_module(visual)
    average = (
      _module_average(decay, visual, module_seed, widened, device) if main else None
    )
    config = _run_config(cfg, budget, source, device, sim)
    config["cnn_precision"] = precision
    config["cnn_activation"] = activation
    config["module_ego_motion"] = ego_motion
    config["module_ema_decay"] = decay
    config["learning_rate"] = learning_rate
    config["processes"] = data_parallel.world_size()
    if main:
      if cfg.overwrite and out_dir.exists():
        shutil.rmtree(out_dir)
      out_dir.mkdir(parents=True, exist_ok=True)
      append_log(out_dir / LOG_NAME, tables.getvalue())
      atomic_write_text(
        out_dir / "distill_config.json", json.dumps(config, indent=2) + "\n"
      )
    trainer = DistillTrainer(
      cfg,
      env,
      actor,
      visual,
      optimizer,
      budget.num_steps_per_env,
      budget.seq_len,
      budget.num_mini_batches,
      networks_on_all_cores=sim == "mujoco",
    )
    save = _Saver(visual, optimizer, teacher_data, sim, config, average)
    samples_per_iteration = (
      budget.num_steps_per_env * env.num_envs * data_parallel.world_size()
    )
    continued = module_seed.data if module_seed and module_seed.continues else None
    totals = _Totals.resumed(continued, start, samples_per_iteration)
    _learn(
      cfg, trainer, out_dir, start, budget, save if main else None, totals, average
    )
    final = out_dir / "final.pt"
    if main:
      save(final, budget.iterations - 1, totals.as_meta(), finished=True)
    return final
  finally:
    env.close()


def _learning_rate(cfg: DistillConfig, seed: _ModuleSeed | None) -> float:
  """Adam's step size for this run: as asked, else that of the checkpoint a run
  continues (where it holds optimizer state), else ``LEARNING_RATE``."""
  if cfg.learning_rate is not None:
    return cfg.learning_rate
  inherited = inherited_learning_rate(seed.data) if seed and seed.continues else None
  return LEARNING_RATE if inherited is None else inherited


def _average_decay(cfg: DistillConfig, seed: _ModuleSeed | None) -> float:
  """The decay of the average of the module's weights this run keeps (0: none).
  A resumed run keeps its own (0 for a run from before the average), so that its
  checkpoints all hold one kind of module: another one is refused. Any other
  run: as asked, else ``DEFAULT_DECAY``."""
  if seed is None or seed.option != "--resume":
    return DEFAULT_DECAY if cfg.module_ema_decay is None else cfg.module_ema_decay
  config = checkpoint_meta(seed.data).get("config") or {}
  kept = float(config.get("module_ema_decay") or 0.0)
  if cfg.module_ema_decay is not None and cfg.module_ema_decay != kept:
    held = (
      f"an average of the module (--module-ema-decay {kept:g})"
      if kept
      else "the raw module (--module-ema-decay 0)"
    )
    raise DribbleError(
      f"--resume continues a run whose checkpoints hold {held}, not "
      f"--module-ema-decay {cfg.module_ema_decay:g}: drop --module-ema-decay (it "
      "follows the run), or start a new run from its last checkpoint with "
      "--init-visual."
    )
  return kept


def _load_training_weights(visual: VisualAdaptationModule, seed: _ModuleSeed) -> None:
  """Where ``seed`` is a checkpoint of an averaged run, put its raw weights into
  ``visual``: training goes on from them, which Adam's moments belong to, not from
  the average it deploys."""
  if TRAINING_VISUAL_KEY not in seed.data:
    return
  try:
    visual.load_state_dict(seed.data[TRAINING_VISUAL_KEY])
  except (RuntimeError, KeyError) as exc:
    raise DribbleError(
      f"{seed.option} '{seed.path}': its raw module weights ({TRAINING_VISUAL_KEY}) "
      f"do not fit the module its average describes ({type(exc).__name__}); the "
      "file is damaged: continue from another checkpoint of the run."
    ) from exc


def _module_average(
  decay: float,
  visual: VisualAdaptationModule,
  seed: _ModuleSeed | None,
  widened: bool,
  device: str,
) -> ModuleAverage | None:
  """The average of the module's weights this run keeps, None at decay 0. A run
  that continues a checkpoint (--resume, --init-visual) continues its average
  where it has one (widened with the module where the module is), else starts
  the average from the module it continues; a fresh or warm-started module's
  first iteration starts it."""
  if decay == 0.0:
    return None
  average = ModuleAverage(visual, decay)
  if seed is None or not seed.continues:
    return average
  saved = checkpoint_meta(seed.data).get(AVERAGE_META_KEY)
  if not saved:
    average.restore(visual.state_dict(), 1)
    return average
  state = seed.data["visual_state_dict"]
  if widened:
    state = with_ego_motion(load_visual(seed.data, seed.path, device)).state_dict()
  average.restore(state, int(saved["iterations"]))
  return average


def _run_config(
  cfg: DistillConfig, budget: DistillPreset, source: Path, device: str, sim: str
) -> dict[str, Any]:
  """The config as run (paths as strings, the budget resolved), for
  ``distill_config.json`` and each checkpoint's metadata."""
  config = {k: str(v) if isinstance(v, Path) else v for k, v in asdict(cfg).items()}
  config.update(
    num_envs=budget.num_envs,
    iterations=budget.iterations,
    num_steps_per_env=budget.num_steps_per_env,
    seq_len=budget.seq_len,
    teacher_mix=budget.teacher_mix,
    teacher_hold_iterations=budget.teacher_hold_iterations,
    teacher_mix_iterations=budget.teacher_mix_iterations,
    num_mini_batches=budget.num_mini_batches,
    source=str(source),
    device=device,
    sim=sim,
  )
  return config


@dataclass
class _Totals:
  """Samples and training seconds of phase 2 so far, across resumes."""

  samples: int
  seconds: float
  per_iteration: int
  timed_from: int | None = None
  """First iteration the seconds count from, where an older checkpoint resumed
  from did not record its time."""

  @classmethod
  def resumed(
    cls, data: dict[str, Any] | None, start: int, per_iteration: int
  ) -> _Totals:
    prior = checkpoint_meta(data) if data is not None else {}
    if "samples" in prior or data is None:
      return cls(
        int(prior.get("samples", 0)),
        float(prior.get("train_seconds", 0.0)),
        per_iteration,
        prior.get("timed_from_iteration"),
      )
    return cls(start * per_iteration, 0.0, per_iteration, start)

  def add(self, seconds: float) -> None:
    self.samples += self.per_iteration
    self.seconds += seconds

  def as_meta(self) -> dict[str, Any]:
    meta: dict[str, Any] = {
      "samples": self.samples,
      "train_seconds": round(self.seconds, 1),
    }
    if self.timed_from is not None:
      meta["timed_from_iteration"] = self.timed_from
    return meta


def _learn(
  cfg: DistillConfig,
  trainer: DistillTrainer,
  out_dir: Path,
  start: int,
  budget: DistillPreset,
  save: _Saver | None,
  totals: _Totals,
  average: ModuleAverage | None = None,
) -> None:
  """Iterations ``start`` to the budget's end: each logged to tensorboard, one
  console line every PROGRESS_EVERY iterations (every one with ``verbose``),
  every ``save_interval``-th saved. ``save`` None: a process other than rank 0
  of a data-parallel run, which trains and writes nothing. ``average``, where
  kept, folds in the module's weights after each iteration."""
  env, iterations = trainer.env, budget.iterations
  writer = SummaryWriter(log_dir=str(out_dir), flush_secs=10) if save else None
  obs, _ = env.reset()
  obs = TensorDict(obs, batch_size=[env.num_envs])
  # Episodes at random points of their length, as phase 1 starts them, so that
  # the rollouts do not all restart together at each time-out.
  env.episode_length_buf = torch.randint_like(
    env.episode_length_buf, high=int(env.max_episode_length)
  )
  clock = time.time()
  for it in range(start, iterations):
    began = time.time()
    logs, obs = trainer.iteration(obs, teacher_mix_at(budget, it))
    # Training time per iteration, so curves count hours without the pauses
    # between sessions (rsl_rl logs its own for phase 1).
    logs["iteration_s"] = time.time() - began
    totals.add(logs["iteration_s"])
    if average is not None:
      average.update(trainer.alg.visual)
      logs["module_average_distance"] = average.distance(trainer.alg.visual)
    if writer is None:
      continue
    for key, value in logs.items():
      writer.add_scalar(key if "/" in key else f"Distill/{key}", value, it)
    done_its = it - start + 1
    last = it + 1 == iterations
    if cfg.verbose or done_its == 1 or last or (it + 1) % PROGRESS_EVERY == 0:
      eta = (time.time() - clock) / done_its * (iterations - it - 1)
      rate = budget.num_steps_per_env * env.num_envs * done_its / (time.time() - clock)
      print(
        f"[distill] it {it + 1}/{iterations}  latent {logs['latent']:.4f}  "
        f"ball_pos_err {logs['ball_pos_error_m']:.3f} m  {rate:.0f} steps/s  "
        f"ETA {datetime.timedelta(seconds=int(eta))}",
        flush=True,
      )
    if save is not None and it % budget.save_interval == 0:
      progress = {"iteration": it, "max_iterations": iterations, **totals.as_meta()}
      save(out_dir / f"model_{it}.pt", it, progress, finished=False)
  if writer is not None:
    writer.close()


class _Saver:
  """Writes phase-2 checkpoints: the visual module and its optimizer beside the
  frozen stage-3 actor, so one file holds the whole deployable policy."""

  def __init__(
    self,
    visual,
    optimizer,
    teacher_data: dict[str, Any],
    sim: str,
    config: dict,
    average: ModuleAverage | None = None,
  ) -> None:
    self.visual, self.optimizer, self.teacher_data = visual, optimizer, teacher_data
    self.sim, self.config, self.average = sim, config, average

  def __call__(self, path: Path, it: int, progress: dict, finished: bool) -> None:
    """Save iteration ``it``; ``progress`` (iteration, budget) goes into the
    metadata of the interval checkpoints."""
    meta = {"phase": 2, "sim": self.sim, **progress, "config": self.config}
    data = {
      "visual_state_dict": self.visual.state_dict(),
      "optimizer_state_dict": self.optimizer.state_dict(),
      "actor_state_dict": self.teacher_data["actor_state_dict"],
      "iter": it,
    }
    if self.average is not None:
      # What every use of the checkpoint runs is the average; the raw weights
      # stay beside it for training to continue from.
      data[TRAINING_VISUAL_KEY] = data["visual_state_dict"]
      data["visual_state_dict"] = self.average.module.state_dict()
      meta[AVERAGE_META_KEY] = self.average.meta()
    data["infos"] = {
      "dribblelab": {
        **meta,
        "finished": finished,
        "stage3": checkpoint_meta(self.teacher_data),
      }
    }
    atomic_save(data, path)


class EpisodeEnds:
  """Episode ends of one iteration, per termination term and per driver: what
  ``Episode_Ends/<term>`` (all episodes, as phase 1 logs them) and
  ``Student_Ends/<term>`` (episodes the student's latent drove) count, and the
  student's mean episode length. A step where several terms fire counts in each,
  as mjlab's ``Episode_Termination`` does."""

  def __init__(self) -> None:
    self.counts: dict[str, float] = {}
    self.student_steps = 0.0

  def add(
    self, env, ended: torch.Tensor, teacher: torch.Tensor, length: torch.Tensor
  ) -> None:
    """One env step: ``ended`` [B] episodes just ended, driven by the teacher
    where ``teacher`` [B], after ``length`` [B] steps."""
    if not ended.any():
      return
    student = ended & ~teacher
    for term in TERMINATIONS:
      fired = env.termination_manager.get_term(term) & ended
      for prefix, mask in ((ENDS_PREFIX, ended), (STUDENT_ENDS_PREFIX, student)):
        key = prefix + term
        self.counts[key] = self.counts.get(key, 0.0) + float((fired & mask).sum())
    key = STUDENT_ENDS_PREFIX + "episodes"
    self.counts[key] = self.counts.get(key, 0.0) + float(student.sum())
    self.student_steps += float(length[student].sum())

  def logs(self) -> dict[str, float]:
    """The counts so far (their tensorboard tags) and the student's mean episode
    length in seconds, then cleared for the next iteration."""
    logs = dict(self.counts)
    episodes = logs.get(STUDENT_ENDS_PREFIX + "episodes", 0.0)
    if episodes:
      logs["student_episode_length_s"] = self.student_steps / episodes * CONTROL_DT_S
    self.counts, self.student_steps = {}, 0.0
    return logs


def require_depth_stride_on(stride: int, sim: str) -> None:
  """A stride the head camera's pixels divide by, on the renderer that casts it."""
  require_depth_stride(stride)
  if stride != 1 and sim != "mujoco":
    raise DribbleError(
      f"--depth-stride {stride} is MuJoCo C's depth renderer's: use --sim mujoco, "
      "or --depth-stride 1 on MuJoCo Warp."
    )


def require_ball_in_image(offset_deg: float) -> None:
  """Refuse a head aim offset that would put the ball it aims from outside the
  image (half the vertical field of view or more)."""
  half_view = t1.DEPTH_FOVY_DEG / 2
  if abs(offset_deg) >= half_view:
    raise DribbleError(
      f"--head-aim-offset-deg {offset_deg}: the ball would leave the image, whose "
      f"vertical view is {t1.DEPTH_FOVY_DEG:g} deg; give less than {half_view:g} "
      "(12 looks about 1 m further ahead)."
    )


class DistillTrainer:
  """One iteration: an on-policy rollout through the env, then the algorithm's
  TBPTT updates over its windows."""

  def __init__(
    self,
    cfg: DistillConfig,
    env,
    actor,
    visual,
    optimizer,
    steps: int,
    seq_len: int,
    num_mini_batches: int = 1,
    networks_on_all_cores: bool = False,
  ):
    """``networks_on_all_cores``: on MuJoCo C, which keeps torch at one thread for
    the physics, run the visual module (acting and updating, while the physics
    waits) on every core (docs/benchmarks.md)."""
    self.alg = LatentDistillation(
      cfg, actor, visual, optimizer, seq_len, num_mini_batches
    )
    if networks_on_all_cores:
      self.alg.act = on_all_cores(self.alg.act)
      self.alg.update = on_all_cores(self.alg.update)
    self.env, self.steps, self.seq_len = env, steps, seq_len
    self.head = env.action_manager.get_term("head")
    self.head.set_aim_pitch_offset(math.radians(cfg.head_aim_offset_deg))
    self.hidden = visual.initial_hidden(env.num_envs, env.device)
    self.episode_start = torch.ones(env.num_envs, dtype=torch.bool, device=env.device)
    self.use_teacher = torch.zeros(env.num_envs, 1, dtype=torch.bool, device=env.device)
    self.episodes = EpisodeEnds()
    self._frames: Frames | None = None

  def _frame_storage(self, obs) -> Frames:
    """The rollout's frames [steps, B, ...], allocated at the first rollout and
    refilled by every later one. A fresh stack of a rollout's depth frames (680 MB
    at 256 envs x 32 steps) is a fresh mapping of memory each iteration, whose
    page faults cost more than the copy itself (docs/benchmarks.md)."""
    if self._frames is None:
      like = {
        "depth": obs["depth"],
        "head": obs[HEAD_GROUP],
        "privileged": obs["privileged"],
        "visible": obs[VISIBILITY_GROUP],
        "proprio": obs["actor"],
        "starts": self.episode_start,
        "teacher": self.use_teacher,
      }
      self._frames = {
        k: torch.empty((self.steps, *v.shape), dtype=v.dtype, device=v.device)
        for k, v in like.items()
      }
    return self._frames

  @torch.no_grad()
  def rollout(self, obs, mix: float) -> tuple[Any, list[torch.Tensor], Frames]:
    """``steps`` env steps; returns the last observation, the GRU state at each
    window's start and the frames the update learns from (refilled by the next
    rollout: copy what must outlive the iteration)."""
    frames = self._frame_storage(obs)
    window_starts = []
    for t in range(self.steps):
      if t % self.seq_len == 0:
        # TBPTT restarts each window from the state the rollout had there.
        window_starts.append(self.hidden.clone())
      self.hidden = self.hidden * (~self.episode_start).float().unsqueeze(-1)
      # Each episode draws its latent's source once, when it starts.
      draw = torch.rand(self.env.num_envs, 1, device=self.env.device) < mix
      start = self.episode_start.unsqueeze(-1)
      self.use_teacher = torch.where(start, draw, self.use_teacher)
      action, out, aim = self.alg.act(obs, self.hidden, self.use_teacher)
      self.hidden = out.hidden
      self.head.set_ball_estimate(*aim)
      frames["depth"][t].copy_(obs["depth"])
      frames["head"][t].copy_(obs[HEAD_GROUP])
      frames["privileged"][t].copy_(obs["privileged"])
      frames["visible"][t].copy_(obs[VISIBILITY_GROUP])
      frames["proprio"][t].copy_(obs["actor"])
      frames["starts"][t].copy_(self.episode_start)
      frames["teacher"][t].copy_(self.use_teacher)
      length = self.env.episode_length_buf + 1
      next_obs, _, terminated, timed_out, _ = self.env.step(action)
      self.episode_start = terminated | timed_out
      self.episodes.add(self.env, self.episode_start, self.use_teacher[:, 0], length)
      obs = type(obs)(next_obs, batch_size=obs.batch_size)
    return obs, window_starts, frames

  def iteration(self, obs, mix: float) -> tuple[dict[str, float], Any]:
    """One rollout and its updates; returns the logs (short names are
    ``Distill/`` scalars, names with a slash full tensorboard tags) and the
    observation the next rollout starts from."""
    obs, window_starts, frames = self.rollout(obs, mix)
    logs = self.alg.update(frames, window_starts)
    teacher_share = self.use_teacher.float().mean().item()
    student_frames = ~frames["teacher"][..., 0]
    if student_frames.any():
      in_view = frames["visible"][..., 0] > 0.5
      logs["student_ball_in_view"] = in_view[student_frames].float().mean().item()
    logs.update(self.episodes.logs())
    return {**logs, "teacher_mix": mix, "teacher_share": teacher_share}, obs
