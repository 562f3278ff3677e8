"""Phase 1: stage-0 PPO, DAgger-regularised PPO for stages 1-3, the curriculum.

A run directory holds one folder per stage (``stage0`` ... ``stage3``), each with
its tensorboard logs, its ``model_<it>.pt`` interval checkpoints and, once the
stage's budget is spent, ``final.pt``. A stage with ``final.pt`` is finished.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass, replace
from datetime import datetime
from pathlib import Path
from typing import Any

import torch
from mjlab.rl import RslRlVecEnvWrapper
from rsl_rl.modules import EmpiricalNormalization

from dribblelab.checkpoints import (
  DribbleError,
  checkpoint_meta,
  final_checkpoint,
  interval_checkpoints,
  load_checkpoint,
  resume_point,
  stage_dir,
)
from dribblelab.configs import TrainConfig
from dribblelab.console import LOG_NAME, append_log, captured_stdout
from dribblelab.device import resolve_device
from dribblelab.errors import require_positive
from dribblelab.files import atomic_write_text
from dribblelab.policy.build import (
  check_matches,
  ego_motion_of,
  read_phase2_checkpoint,
)
from dribblelab.sim import resolve_backend
from dribblelab.sim.env import build_env, task_cfg
from dribblelab.spec import AVOIDANCE_NAMES
from dribblelab.tasks.dribble.avoidance import apply_avoidance, avoidance_variant
from dribblelab.tasks.dribble.env_cfg import (
  set_depth_stride,
  set_module_in_loop,
  set_phantom_share,
)
from dribblelab.tasks.dribble.mdp.privileged_errors import PrivilegedErrors
from dribblelab.tasks.dribble.rl_cfg import dribble_runner_cfg
from dribblelab.tasks.dribble.stages import (
  ROBUST_MODULE_TASK_ID,
  ROBUST_TASK_ID,
  WALK_TASK_ID,
  stage_task_id,
)
from dribblelab.train.mixed_precision import resolve_update_precision
from dribblelab.train.presets import PHASE1_PRESETS as PRESETS
from dribblelab.train.presets import ROBUST, STAGE_IDS, WALK
from dribblelab.train.runner import DribbleRunner

FRESH_LEARNING_RATE = 1.0e-3
"""PPO's initial step size for a policy from random weights (rsl_rl's default)."""
UNSEEN_VAR = 1.0e-6
"""Running variance under which a normalised input counts as never seen varying."""


@dataclass
class ResolvedStage:
  """A :class:`TrainConfig` with every default filled in and validated."""

  stage: int | str
  run_dir: Path
  preset: str
  sim: str
  num_envs: int
  iterations: int
  num_steps_per_env: int
  save_interval: int
  learning_rate: float
  init_std: float
  entropy_coef: float
  imitation_coef: float
  avoidance: str
  imitation_warmup: int | None
  phantom_share: float | None
  module_in_loop: Path | None
  """The phase-2 checkpoint whose module estimates the actor's privileged inputs."""
  update_precision: str
  """fp32 or bf16, resolved for the device."""
  device: str
  seed: int
  init: Path | None
  teacher: Path | None
  resume_from: Path | None
  overwrite: bool


def resolve_preset(name: str, device: str) -> str:
  if name == "auto":
    return "paper" if device.startswith("cuda") else "smoke"
  return name


def default_run_dir() -> Path:
  return Path("runs") / datetime.now().strftime("%Y-%m-%d_%H-%M-%S")


def resolve_stage(cfg: TrainConfig) -> ResolvedStage:
  """Validate a stage request before anything is written."""
  if cfg.stage not in (WALK, *STAGE_IDS, ROBUST):
    raise DribbleError(
      f"unknown stage {cfg.stage}: choose one of walk, 0, 1, 2, 3, robust."
    )
  device = resolve_device(cfg.device)
  sim = resolve_backend(cfg.sim, device)
  preset_name = resolve_preset(cfg.preset, device)
  preset = PRESETS[preset_name]
  require_positive(
    num_envs=cfg.num_envs,
    iterations=cfg.iterations,
    save_interval=cfg.save_interval,
    num_steps_per_env=cfg.num_steps_per_env,
    learning_rate=cfg.learning_rate,
    init_std=cfg.init_std,
  )
  if cfg.entropy_coef is not None and cfg.entropy_coef < 0:
    raise DribbleError(f"--entropy-coef must be >= 0, got {cfg.entropy_coef}.")
  if cfg.imitation_coef < 0:
    raise DribbleError(f"--imitation-coef must be >= 0, got {cfg.imitation_coef}.")
  if cfg.avoidance not in AVOIDANCE_NAMES:
    raise DribbleError(
      f"--avoidance {cfg.avoidance}: choose one of {', '.join(AVOIDANCE_NAMES)}."
    )
  if cfg.phantom_share is not None:
    if cfg.stage != ROBUST:
      raise DribbleError(
        f"--phantom-share applies to the robust fine-tune only, not to stage "
        f"{cfg.stage}: drop it or pass --stage robust."
      )
    try:  # the errors' own check of the share, before anything is written
      PrivilegedErrors(phantom_share=cfg.phantom_share)
    except ValueError as exc:
      raise DribbleError(f"--phantom-share: {exc}") from exc
  if cfg.module_in_loop is not None:
    require_module_in_loop_applies(cfg)
  run_dir = cfg.run_dir if cfg.run_dir is not None else default_run_dir()
  here = stage_dir(run_dir, cfg.stage)
  resume_from = resume_point(here, cfg.resume, cfg.overwrite, f"stage {cfg.stage}")

  init = teacher = None
  if cfg.stage in (WALK, 0):
    if cfg.from_scratch and cfg.init is not None:
      raise DribbleError("--init and --from-scratch contradict each other: pick one.")
    walker = final_checkpoint(run_dir, WALK)
    # Stage 0 starts from the run's walker unless told otherwise; the walk itself
    # starts from --init only.
    default = walker if cfg.stage == 0 and walker.is_file() else None
    init = None if cfg.from_scratch else (cfg.init or default)
    if init is not None and resume_from is None and not init.is_file():
      raise DribbleError(
        f"--init '{init}' does not exist: check the path or drop --init."
      )
  if cfg.stage not in (WALK, 0):
    previous = 3 if cfg.stage == ROBUST else int(cfg.stage) - 1
    init = cfg.init if cfg.init is not None else final_checkpoint(run_dir, previous)
    teacher = cfg.teacher if cfg.teacher is not None else final_checkpoint(run_dir, 0)
    if not teacher.is_file():
      raise DribbleError(
        f"stage {cfg.stage} needs the frozen stage-0 teacher, but '{teacher}' does not exist: "
        "train stage 0 first or pass --teacher PATH."
      )
    if resume_from is None and not init.is_file():
      raise DribbleError(
        f"stage {cfg.stage} starts from stage {previous}, but '{init}' does not exist: "
        f"train stage {previous} first or pass --init PATH."
      )
  return ResolvedStage(
    stage=cfg.stage,
    run_dir=run_dir,
    preset=preset_name,
    sim=sim,
    num_envs=cfg.num_envs or preset.num_envs,
    iterations=cfg.iterations or preset.budget(cfg.stage),
    num_steps_per_env=cfg.num_steps_per_env or preset.num_steps_per_env,
    save_interval=cfg.save_interval or preset.save_interval,
    learning_rate=(
      FRESH_LEARNING_RATE if cfg.learning_rate is None else cfg.learning_rate
    ),
    init_std=cfg.init_std,
    entropy_coef=(
      preset.entropy_coef if cfg.entropy_coef is None else cfg.entropy_coef
    ),
    imitation_coef=cfg.imitation_coef,
    avoidance=cfg.avoidance,
    imitation_warmup=cfg.imitation_warmup,
    phantom_share=cfg.phantom_share,
    module_in_loop=cfg.module_in_loop,
    update_precision=resolve_update_precision(cfg.update_precision, device),
    device=device,
    seed=cfg.seed,
    init=init,
    teacher=teacher,
    resume_from=resume_from,
    overwrite=cfg.overwrite,
  )


def require_module_in_loop_applies(cfg: TrainConfig) -> None:
  """Refuse --module-in-loop where it means nothing, before anything is written
  (a missing or foreign file is refused where it is read, in
  :func:`train_stage`)."""
  if cfg.stage != ROBUST:
    raise DribbleError(
      f"--module-in-loop applies to the robust fine-tune only, not to stage "
      f"{cfg.stage}: drop it or pass --stage robust."
    )
  if cfg.phantom_share is not None:
    raise DribbleError(
      "--phantom-share sets the modelled errors of the privileged inputs, and "
      "--module-in-loop replaces them by the module's own: pass one of them."
    )


def require_same_training(resume_data: dict[str, Any], stage: ResolvedStage) -> None:
  """Refuse to resume a stage under another avoidance variant or module in the
  loop than it was trained with: the run would mix two trainings."""
  config = checkpoint_meta(resume_data).get("config") or {}
  avoidance = config.get("avoidance", "paper")
  if avoidance != stage.avoidance:
    raise DribbleError(
      f"{stage.resume_from} was trained with --avoidance {avoidance}: resume "
      f"with --avoidance {avoidance}, or train afresh into another --run-dir."
    )
  module = config.get("module_in_loop")
  if module != (None if stage.module_in_loop is None else str(stage.module_in_loop)):
    raise DribbleError(
      f"{stage.resume_from} was trained with --module-in-loop {module}: resume "
      "with the same, or train afresh into another --run-dir."
    )


def inherited_learning_rate(init: dict[str, Any]) -> float | None:
  """The step size the schedule of ``init`` had reached when it was saved, or None
  when it holds no optimizer state.

  A fresh Adam at 1e-3 on a trained policy moves it far: after stage 0's first
  update from the walker (whose schedule had settled at 1.1e-4) the falls per step
  of the 1,024 envs rose from 2 to 32 in the next iteration, about 15 on average
  over the first 25 (docs/training.md)."""
  groups = (init.get("optimizer_state_dict") or {}).get("param_groups") or []
  rate = groups[0].get("lr") if groups else None
  return float(rate) if isinstance(rate, (int, float)) and rate > 0 else None


def runner_cfg_dict(stage: ResolvedStage) -> dict[str, Any]:
  """The rsl_rl runner configuration, as the dict rsl_rl consumes."""
  cfg = dribble_runner_cfg()
  cfg.seed = stage.seed
  cfg.num_steps_per_env = stage.num_steps_per_env
  cfg.max_iterations = stage.iterations
  cfg.save_interval = stage.save_interval
  cfg.algorithm.learning_rate = stage.learning_rate
  cfg.algorithm.entropy_coef = stage.entropy_coef
  assert cfg.actor.distribution_cfg is not None
  cfg.actor.distribution_cfg["init_std"] = stage.init_std
  cfg.algorithm.imitation_coef = stage.imitation_coef
  variant = avoidance_variant(stage.avoidance)
  cfg.algorithm.imitation_gate_m = variant.imitation_gate_m
  cfg.algorithm.imitation_student_masked = variant.imitation_student_masked
  cfg.algorithm.imitation_detour_m = (
    variant.detour_clearance_m if variant.imitation_detour else None
  )
  cfg.algorithm.imitation_detour_near_m = variant.detour_near_m
  cfg.algorithm.imitation_gate_robot_way = variant.imitation_gate_robot_way
  if variant.actor_bends_command:
    cfg.actor.command_bend_m = variant.detour_clearance_m
    cfg.actor.command_bend_near_m = variant.detour_near_m
  cfg.algorithm.imitation_warmup_iterations = (
    variant.imitation_warmup_iterations
    if stage.imitation_warmup is None
    else stage.imitation_warmup
  )
  cfg.algorithm.freeze_encoder = stage.stage == ROBUST
  cfg.algorithm.update_precision = stage.update_precision
  cfg.upload_model = False
  return asdict(cfg)


def build_vec_env(
  task_id: str,
  num_envs: int,
  device: str,
  seed: int,
  play: bool = False,
  sim: str = "auto",
  avoidance: str = "paper",
  phantom_share: float | None = None,
  module_in_loop: Path | None = None,
  depth_stride: int = 1,
):
  """An mjlab env of ``task_id`` on backend ``sim`` with the rewards of avoidance
  variant ``avoidance``, wrapped for rsl_rl; ``phantom_share`` replaces the
  task's share of phantom obstacles in perturbed privileged inputs;
  ``module_in_loop`` is the phase-2 checkpoint whose module estimates them (task
  Dribble-T1-Robust-Module); ``depth_stride`` the head camera's
  (``env_cfg.set_depth_stride``)."""
  env_cfg = task_cfg(task_id, play=play)
  set_depth_stride(env_cfg, depth_stride)
  apply_avoidance(env_cfg, avoidance)
  if phantom_share is not None:
    set_phantom_share(env_cfg, phantom_share)
  if module_in_loop is not None:
    set_module_in_loop(env_cfg, str(module_in_loop))
  return RslRlVecEnvWrapper(build_env(env_cfg, num_envs, device, sim, seed=seed))


def widen_unseen_inputs(model: torch.nn.Module) -> int:
  """Give unit variance to the inputs ``model``'s normaliser never saw vary; returns
  how many it widened.

  A stage inherits the previous one's normaliser statistics with their count (about
  5e8 samples at paper scale). An input that was constant there (the obstacle terms
  in stages 0-1, ``obstacle_vel`` in stage 2, the ball for a walker) has variance 0,
  rsl_rl divides by std + 0.01, and with that count the new data moves the
  statistics by about 1e-5 per step: a 2 m obstacle would enter the critic as over
  100 at first, about 50 after one iteration and still 7 after 100. Unit variance
  is the scale of these inputs (metres, m/s, a 0/1 flag); the mean is kept, so the
  value seen so far still normalises to 0 and the network's output on the previous
  stage's states is unchanged. The count is kept too: the other inputs' statistics
  stay as trained.
  """
  normalizer = getattr(model, "obs_normalizer", None)
  if not isinstance(normalizer, EmpiricalNormalization):
    return 0
  # rsl_rl keeps the statistics in buffers and offers no setter.
  unseen = normalizer._var < UNSEEN_VAR  # [1, D]
  normalizer._var[unseen] = 1.0
  normalizer._std[unseen] = 1.0
  return int(unseen.sum())


def train_stage(cfg: TrainConfig) -> Path:
  """Train one stage to its budget; returns its final checkpoint."""
  stage = resolve_stage(cfg)
  task_id = task_of(stage.stage, stage.module_in_loop is not None)
  # Read every input checkpoint before anything is written.
  # A resumed stage continues from its own checkpoint; --init only seeds a new one.
  init_data = None
  if stage.init and not stage.resume_from:
    init_data = load_checkpoint(stage.init, "--init checkpoint")
    inherited = inherited_learning_rate(init_data)
    if cfg.learning_rate is None and inherited is not None:
      stage = replace(stage, learning_rate=inherited)
  teacher_data = (
    load_checkpoint(stage.teacher, "--teacher checkpoint") if stage.teacher else None
  )
  resume_data = (
    load_checkpoint(stage.resume_from, "resume checkpoint")
    if stage.resume_from
    else None
  )

  if resume_data is not None:
    require_same_training(resume_data, stage)
  if stage.module_in_loop is not None:
    # Refused if missing or not a phase-2 checkpoint. Its module may have been
    # distilled beside an actor of another encoder: the loop hands the actor the
    # module's estimate, which the actor's own encoder maps to its latent, and never
    # the module's latent (as latent source ``encoder`` acts).
    module = read_phase2_checkpoint(stage.module_in_loop, "--module-in-loop")
    if ego_motion_of(module):
      # The loop's term runs inside the observation manager, before this step's
      # proprioception exists: it has none to give the module.
      raise DribbleError(
        f"--module-in-loop '{stage.module_in_loop}' holds a visual module that "
        "reads the robot's own motion (phase 2's --module-ego-motion), which the "
        "loop cannot give it: pass a module trained without it."
      )
  here = stage_dir(stage.run_dir, stage.stage)
  # Quiet, the env's manager tables and the runner's model printout are kept for
  # train.log, written once the stage's folder exists.
  with captured_stdout(cfg.verbose) as env_tables:
    env = build_vec_env(
      task_id,
      stage.num_envs,
      stage.device,
      stage.seed,
      sim=stage.sim,
      avoidance=stage.avoidance,
      phantom_share=stage.phantom_share,
      module_in_loop=stage.module_in_loop,
    )
  meta = {
    "stage": stage.stage,
    "task_id": task_id,
    "sim": stage.sim,
    "max_iterations": stage.iterations,
    "config": {
      k: str(v) if isinstance(v, Path) else v for k, v in asdict(stage).items()
    },
  }
  with captured_stdout(cfg.verbose) as runner_tables:
    runner = DribbleRunner(
      env,
      runner_cfg_dict(stage),
      str(here),
      stage.device,
      meta=meta,
      verbose=cfg.verbose,
    )
  try:
    for data, path, what in (
      (init_data, stage.init, "--init checkpoint"),
      (teacher_data, stage.teacher, "--teacher checkpoint"),
      (resume_data, stage.resume_from, "resume checkpoint"),
    ):
      if data is not None:
        check_matches(data, runner.alg.get_policy(), path, what)
    if init_data is not None:
      check_matches(
        init_data,
        runner.alg.critic,
        stage.init,
        "--init checkpoint",
        "critic_state_dict",
      )
    if stage.overwrite and here.exists():
      shutil.rmtree(here)
    here.mkdir(parents=True, exist_ok=True)
    atomic_write_text(
      here / "train_config.json", json.dumps(meta["config"], indent=2) + "\n"
    )
    append_log(here / LOG_NAME, env_tables.getvalue() + runner_tables.getvalue())

    if teacher_data is not None:
      runner.alg.teacher_from(teacher_data, stage.teacher, "--teacher checkpoint")
    if resume_data is not None:
      runner.load_state(resume_data)
      start = runner.current_learning_iteration
    else:
      if init_data is not None:
        widened = runner.alg.start_from(init_data, stage.init, "--init checkpoint")
        for name, count in widened.items():
          if count:
            print(
              f"[dribble] {name}: {count} inputs the previous stage never saw "
              "vary are normalised with unit variance."
            )
      start = 0
    remaining = stage.iterations - start
    if remaining > 0:
      # Each env starts at a random point of its episode (as mjlab's own train
      # script does): otherwise every start and resume restarts all envs at once,
      # their time-outs come in one burst 1,500 steps later, and until then the
      # episode ends logged are only the successes and falls.
      runner.learn(num_learning_iterations=remaining, init_at_random_ep_len=True)
    final = final_checkpoint(stage.run_dir, stage.stage)
    runner.save(str(final), finished=True)
    return final
  finally:
    env.close()


def task_of(stage: int | str, module_in_loop: bool = False) -> str:
  """The task a stage trains on (the robust fine-tune's with a module in the loop:
  Dribble-T1-Robust-Module)."""
  if stage == WALK:
    return WALK_TASK_ID
  if stage == ROBUST:
    return ROBUST_MODULE_TASK_ID if module_in_loop else ROBUST_TASK_ID
  return stage_task_id(int(stage))


def is_finished(run_dir: Path, stage: int | str) -> bool:
  path = final_checkpoint(run_dir, stage)
  if not path.is_file():
    return False
  return bool(checkpoint_meta(load_checkpoint(path)).get("finished"))


def curriculum(cfg: TrainConfig) -> list[Path]:
  """Stages 0 to 3 in order into one run directory, skipping finished stages and
  resuming an interrupted one."""
  if cfg.iterations is not None:
    raise DribbleError(
      "--iterations sets one stage's budget; for the curriculum use --preset."
    )
  run_dir = cfg.run_dir if cfg.run_dir is not None else default_run_dir()
  finals = []
  # The walking stage comes first on the CPU preset (a humanoid that cannot step
  # earns nothing from a ball), or wherever a run already holds one.
  device = resolve_device(cfg.device)
  with_walk = not cfg.from_scratch and (
    resolve_preset(cfg.preset, device) == "cpu"
    or bool(interval_checkpoints(stage_dir(run_dir, WALK)))
  )
  for stage in ((WALK,) if with_walk else ()) + STAGE_IDS:
    if is_finished(run_dir, stage) and not cfg.overwrite:
      print(f"[dribble] stage {stage} already finished in {run_dir}; skipping.")
      finals.append(final_checkpoint(run_dir, stage))
      continue
    has_partial = bool(interval_checkpoints(stage_dir(run_dir, stage)))
    stage_cfg = replace(
      cfg, stage=stage, run_dir=run_dir, resume=has_partial and not cfg.overwrite
    )
    print(f"[dribble] stage {stage}: training into {stage_dir(run_dir, stage)}")
    finals.append(train_stage(stage_cfg))
  return finals
