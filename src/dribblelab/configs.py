"""The configs of every `dribble` command, and the defaults they show.

This module imports only the standard library, tyro and light project modules (no
torch, no mjlab), so `dribble --help` and the parsing of any command answer at
once; the command modules import their config from here and do the heavy work."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Annotated, Literal, get_args

import tyro

from dribblelab.arguments import (
  COUNT,
  FRACTION,
  INPUT_DIR,
  INPUT_FILE,
  INPUT_OUTPUT_DIR,
  INPUT_PATH,
  NON_NEGATIVE,
  OUTPUT_DIR,
  OUTPUT_FILE,
  PORT,
  POSITIVE,
)
from dribblelab.errors import DribbleError
from dribblelab.sim import SimBackend
from dribblelab.spec import (
  ACTION_INIT_STD,
  CONDITIONS,
  IMITATION_COEF_DEFAULT,
  AvoidanceName,
  CnnActivation,
  CnnPrecisionName,
  Condition,
  LatentSource,
  ShippedName,
  UpdatePrecisionName,
)

StageId = Literal["walk", 0, 1, 2, 3, "robust"]
PresetName = Literal["auto", "smoke", "cpu", "paper"]
"""The presets of phase 1 and phase 2 alike (one name sizes both; phase 2's cpu
preset by the measured phase-2 throughput of the 2-core machine, docs/training.md)."""
PolicyKind = Literal[
  "auto",
  "privileged",
  "deployable",
  "random",
  "zero",
  "shipped-privileged",
  "shipped-deployable",
  "shipped-stage3",
]
"""shipped-*: a policy that ships with the package (models/manifest.json), no
CHECKPOINT argument."""
OutOfView = Literal["none", "ground-truth"]
OUT_OF_VIEW_MODES: tuple[str, ...] = get_args(OutOfView)


def require_out_of_view(mode: str) -> None:
  """Raise unless ``mode`` is an out-of-view mode (a config built in Python, which
  tyro's choices do not check)."""
  if mode not in OUT_OF_VIEW_MODES:
    raise DribbleError(
      f"--out-of-view {mode}: choose {' or '.join(OUT_OF_VIEW_MODES)}."
    )


OracleTerm = Literal[
  "ball_pos", "ball_vel", "obstacle_pos", "obstacle_vel", "obstacle_present", "none"
]
"""A privileged term the deployable policy may be given (``dribble eval --oracle``),
or ``none``: no term, only the phase-1 encoder's latent on the module's estimate,
the control that separates the two changes an oracle run makes."""

ViewerKind = Literal["auto", "native", "viser"]

DEFAULT_HOST = "127.0.0.1"
"""Loopback: the viewer has no authentication, and whoever reaches it can
watch and drive the simulation."""
DEFAULT_PORT = 8080


@dataclass(kw_only=True)
class SimConfig:
  """What every command that builds an environment takes: where torch runs and
  which physics backend steps the simulation."""

  device: str = "auto"
  """auto (CUDA if available), cpu, or a torch device such as cuda:1."""
  sim: SimBackend = "auto"
  """Physics backend: auto (Warp on CUDA, MuJoCo C on the CPU), warp or mujoco."""


@dataclass(kw_only=True)
class TrainConfig(SimConfig):
  """Train one phase-1 stage (or, through `dribble curriculum`, all four)."""

  stage: StageId = 0
  """Curriculum stage: walk (locomotion, no ball), 0 (ball far), 1 (ball near),
  2 (static blocker), 3 (attacker); or robust, our addition: stage 3 fine-tuned
  on all three conditions with the visual module's kind of errors in its
  privileged inputs and its encoder frozen (RUN/robust, from RUN/stage3)."""
  run_dir: Annotated[Path | None, OUTPUT_DIR] = None
  """Run directory; default: a fresh timestamped folder under runs/."""
  preset: PresetName = "auto"
  """smoke (CPU, minutes), cpu (real training on a CPU) or paper (GPU scale);
  auto picks paper on CUDA and smoke otherwise."""
  num_envs: Annotated[int | None, COUNT] = None
  """Parallel environments (default: the preset's)."""
  iterations: Annotated[int | None, COUNT] = None
  """PPO iterations for this stage (default: the preset's budget for the stage)."""
  learning_rate: Annotated[float | None, POSITIVE] = None
  """Initial Adam learning rate (PPO's adaptive KL schedule adjusts it); default:
  1e-3 from random weights, and from --init (the walker, the previous stage) the
  rate that checkpoint's schedule had reached."""
  init_std: Annotated[float, POSITIVE] = ACTION_INIT_STD
  """Initial std of the Gaussian over actions (a fresh stage 0 only; later stages
  inherit the std they are initialised from)."""
  entropy_coef: Annotated[float | None, NON_NEGATIVE] = None
  """PPO's entropy bonus (default: the preset's; 0.01, or 0.001 on cpu)."""
  imitation_coef: Annotated[float, NON_NEGATIVE] = IMITATION_COEF_DEFAULT
  """lambda_imit of the DAgger term in stages 1-3 (ignored in stage 0)."""
  avoidance: AvoidanceName = "paper"
  """Obstacle-avoidance variant (tasks/dribble/avoidance.py): paper (the paper's
  reward terms and our imitation term, the reference), gated (no imitation near an
  obstacle), detour (gated, tracking rewards bent around a blocker, dense
  proximity costs) or masked (detour's rewards, the imitation term on the state
  with the obstacle absent for student and teacher alike), guided (detour's
  rewards, the teacher told the command bent around the blocker), guided-near
  (the bend held beside the blocker too), dagger (guided-near, its first 60
  iterations DAgger's supervised update alone), firm (dagger, its obstacle
  costs 3x and the ball's reaching 0.6 m), wide (firm, its costs 2x again and
  the robot's reaching 0.8 m), steer (firm, and a cost on the ball rolling at
  a blocking obstacle), halt (firm, and an episode ends when the robot touches
  a static blocker) or bent (firm, and the actor itself reads the command bent
  around the obstacle it is given). Only stages with obstacles (2, 3, robust) feel
  it."""
  imitation_warmup: Annotated[int | None, NON_NEGATIVE] = None
  """Iterations at the stage's start that learn by DAgger's supervised update
  alone (the imitation term toward the teacher, no PPO surrogate); default: the
  avoidance variant's (60 for dagger, 0 for the others)."""
  phantom_share: float | None = None
  """Robust stage only: share of obstacle-free episodes whose privileged inputs
  report a phantom obstacle (default 0.5, the reference fine-tune's). Fewer
  phantoms train the obstacle inputs away less."""
  module_in_loop: Path | None = None
  """Robust stage only: a phase-2 checkpoint whose frozen visual module estimates
  the actor's privileged inputs from depth at every step, the head aimed from its
  ball estimate (task Dribble-T1-Robust-Module): the actor trains on the inputs
  the deployable policy with ``--latent-source encoder`` gives it on a robot.
  Our addition; the module may have been distilled beside another actor: the
  --init actor's own encoder maps its estimate, and its latent is not read.
  It renders depth and runs the module in fp32 at every step: about 1,200
  samples/s at 512 envs on two cores, against 4,800 at 1,024 for the privileged
  fine-tune (docs/training.md)."""
  update_precision: UpdatePrecisionName = "auto"
  """How PPO's update computes its MLPs: fp32 (the path of sessions 1-14), bf16
  (CPU autocast on fp32 weights, each model's output layer kept fp32; the update
  about 2x faster on a CPU with bf16 matrix units, the same learning curve in a
  check: docs/benchmarks.md) or auto (bf16 on such a CPU, fp32 elsewhere and on
  CUDA). The rollout's policy always runs in fp32."""
  init: Annotated[Path | None, INPUT_FILE] = None
  """Checkpoint to start from; default for stage N>0: the run's stage N-1 final.pt,
  for stage 0: the run's walk/final.pt when it exists (see --from-scratch), for
  robust: the run's stage3/final.pt."""
  from_scratch: bool = False
  """Stage 0 from random weights even if the run has a trained walker (the
  paper's path)."""
  teacher: Annotated[Path | None, INPUT_FILE] = None
  """Frozen teacher for stages 1-3; default: the run's stage-0 final.pt."""
  resume: bool = False
  """Continue this stage from its last interval checkpoint."""
  overwrite: bool = False
  """Replace this stage's existing checkpoints and logs."""
  seed: Annotated[int, NON_NEGATIVE] = 42
  """Seed of the environments and of the policy's initialisation."""
  save_interval: Annotated[int | None, COUNT] = None
  """Iterations between checkpoints (default: the preset's)."""
  num_steps_per_env: Annotated[int | None, COUNT] = None
  """Rollout length per iteration (default: the preset's)."""
  verbose: bool = False
  """Print rsl_rl's full block every iteration and the env's manager tables; by
  default one line every 10 iterations, the rest into RUN/<stage>/train.log."""


@dataclass(kw_only=True)
class CurriculumConfig(SimConfig):
  """Train stages 0-3 in order into one run directory, skipping finished stages."""

  run_dir: Annotated[Path | None, OUTPUT_DIR] = None
  """Run directory; default: a fresh timestamped folder under runs/."""
  preset: PresetName = "auto"
  """smoke (CPU, minutes), cpu (real training on a CPU, with the walking stage
  first) or paper (GPU scale); auto picks paper on CUDA and smoke otherwise."""
  num_envs: Annotated[int | None, COUNT] = None
  """Parallel environments (default: the preset's)."""
  learning_rate: Annotated[float | None, POSITIVE] = None
  """Initial Adam learning rate of every stage; default: 1e-3 from random weights,
  and for a stage started from the one before, the rate that one ended at."""
  entropy_coef: Annotated[float | None, NON_NEGATIVE] = None
  """PPO's entropy bonus of every stage (default: the preset's; 0.01, or 0.001 on
  cpu)."""
  imitation_coef: Annotated[float, NON_NEGATIVE] = IMITATION_COEF_DEFAULT
  """lambda_imit of the DAgger term in stages 1-3."""
  avoidance: AvoidanceName = "paper"
  """Obstacle-avoidance variant of every stage (see `dribble train --help`)."""
  from_scratch: bool = False
  """No walking stage: stage 0 from random weights (the paper's path)."""
  overwrite: bool = False
  """Retrain every stage, replacing what the run directory holds."""
  seed: Annotated[int, NON_NEGATIVE] = 42
  """Seed of the environments and of the policy's initialisation."""
  verbose: bool = False
  """Print rsl_rl's full block every iteration and the env's manager tables; by
  default one line every 10 iterations, the rest into RUN/<stage>/train.log."""

  def to_train(self) -> TrainConfig:
    return TrainConfig(**{f.name: getattr(self, f.name) for f in fields(self)})


@dataclass(kw_only=True)
class DistillConfig(SimConfig):
  """Phase 2: distil the privileged latent into the depth-based visual module."""

  run_dir: Annotated[Path | None, OUTPUT_DIR] = None
  """Run directory of phase 1; phase 2 writes into RUN/phase2."""
  checkpoint: Annotated[Path | None, INPUT_FILE] = None
  """Frozen stage-3 policy; default: RUN/stage3/final.pt. A robust fine-tune of it
  (RUN/robust/final.pt) works too: its encoder is stage 3's."""
  out_dir: Annotated[Path | None, OUTPUT_DIR] = None
  """Phase 2's folder; default: RUN/phase2."""
  init_visual: Annotated[Path | None, INPUT_FILE] = None
  """Continue a finished phase-2 checkpoint under the actor of --checkpoint: its
  visual module, optimizer state, iteration count and totals are the start, so
  --iterations counts from its first iteration (the same number adds none: the
  module is paired with the new actor as it is). A shipped policy's weights
  (models/shipped-deployable.pt) work too; Adam then starts afresh. Refused
  unless the two actors share the privileged encoder, whose latent the module
  was trained to produce, or --latent-source is encoder (the actor's own encoder
  then reads the module's estimate, never its latent)."""
  warm_start_visual: Annotated[Path | None, INPUT_FILE] = None
  """Start a fresh phase 2 (iteration 0, Adam afresh, the preset's teacher
  schedule) from the visual module's weights in this phase-2 checkpoint or shipped
  policy, for an actor of any encoder: what its CNN learned about depth images is
  kept, and it learns to produce the new actor's latent."""
  preset: PresetName = "auto"
  """smoke (CPU, minutes), cpu (real training on a 2-core CPU, hours) or paper (GPU
  scale); auto picks paper on CUDA and smoke otherwise."""
  num_envs: Annotated[int | None, COUNT] = None
  """Parallel environments (default: the preset's)."""
  iterations: Annotated[int | None, COUNT] = None
  """Training iterations (default: the preset's)."""
  num_steps_per_env: Annotated[int | None, COUNT] = None
  """Rollout length per iteration."""
  seq_len: Annotated[int | None, COUNT] = None
  """Truncated-BPTT window (frames); divides the rollout length."""
  num_mini_batches: Annotated[int | None, COUNT] = None
  """Groups the envs of each window are split into, one optimizer step each
  (default: the preset's; 8 on cpu and paper)."""
  learning_rate: Annotated[float | None, POSITIVE] = None
  """Adam learning rate of the visual module (default: the step size of the
  checkpoint a run continues, --resume or --init-visual, else 5e-4). Given, it
  replaces the step size a continued checkpoint's optimizer state carries."""
  lambda_ball_pos: Annotated[float, NON_NEGATIVE] = 1.0
  """Weight of the ball-position auxiliary loss (m^2)."""
  lambda_ball_vel: Annotated[float, NON_NEGATIVE] = 0.5
  """Weight of the ball-velocity auxiliary loss ((m/s)^2)."""
  lambda_obs_pos: Annotated[float, NON_NEGATIVE] = 0.5
  """Weight of the obstacle-position auxiliary loss (m^2), counted while present."""
  lambda_obs_vel: Annotated[float, NON_NEGATIVE] = 0.25
  """Weight of the obstacle-velocity auxiliary loss, counted while present."""
  lambda_obs_present: Annotated[float, NON_NEGATIVE] = 0.5
  """Weight of the obstacle-presence classification loss (binary cross-entropy)."""
  lambda_ball_visible: Annotated[float, NON_NEGATIVE] = 0.5
  """Weight of the ball-in-view classification loss (binary cross-entropy): the
  head searches for the ball when this head says it is out of view."""
  teacher_mix: Annotated[float | None, FRACTION] = None
  """Initial probability that an episode acts on the teacher's latent throughout
  (default: the preset's; 1.0 on cpu, 0.5 at paper scale)."""
  teacher_hold_iterations: Annotated[int | None, NON_NEGATIVE] = None
  """Iterations during which that probability stays at its initial value
  (default: the preset's; 60 on cpu, 0 at paper scale)."""
  teacher_mix_iterations: Annotated[int | None, NON_NEGATIVE] = None
  """Iterations after the hold over which that probability falls linearly to 0
  (default: the preset's; 100 on cpu, 200 at paper scale)."""
  depth_stride: int = 1
  """MuJoCo C renders the head camera with one ray through the centre of each
  stride x stride block of pixels, its depth given to the whole block: the CNN
  still reads 108 x 192 frames, from 1 / stride^2 of the rays (1, 2, 3 or 4).
  At 2 phase 2 runs 10-15% faster here, but the module's ball-velocity error
  grew 16-21% (docs/benchmarks.md, issue 28). Evaluation and the robot's camera
  give full frames whatever a module was trained on."""
  cnn_precision: CnnPrecisionName = "auto"
  """How the CNN computes: fp32, bf16 (CPU autocast on fp32 weights, about 2x
  faster forward and backward on this project's CPU, docs/benchmarks.md) or auto
  (bf16 where the CPU multiplies bf16 in hardware: AMX or AVX512-BF16; fp32
  elsewhere and on CUDA). Evaluation and export always run fp32."""
  cnn_activation: CnnActivation | None = None
  """The CNN's nonlinearity: elu (every shipped module) or relu (the same layers;
  phase 2 costs less per iteration on a CPU, docs/benchmarks.md, issue 28). Default:
  that of the checkpoint the module continues (--init-visual, --warm-start-visual,
  --resume), elu for a fresh module. Saved in the checkpoint, which every later use
  (evaluation, export) builds with."""
  module_ego_motion: bool | None = None
  """Ours, off in the paper's module: the GRU also reads how the robot itself moves
  (the actor's proprioception without its ball-velocity command), so that it can
  carry a blocker it has walked past and no longer sees (issue 25). Default: as the
  checkpoint the module continues, off for a fresh module. True with an
  --init-visual or --warm-start-visual module that lacks it widens that module:
  its GRU's weights on the new inputs start at zero, so it first computes what it
  did. Saved in the checkpoint; the exported graph feeds it from its proprio
  input."""
  module_ema_decay: Annotated[float | None, NON_NEGATIVE] = None
  """Ours (0 is the paper's module): above 0, checkpoints, evaluation and export
  use an exponential moving average of the module's weights, updated once per
  iteration with this decay (0.95: about the last 20 iterations), while training
  goes on from the raw weights, which each checkpoint keeps for --resume and
  --init-visual (--warm-start-visual takes the average). Without it one run's
  checkpoints 20 iterations apart scored 57 and 79% on the same static scenes;
  with 0.95, four of them 81-87% (issue 25, docs/training.md, session 27).
  Default: a resumed run's own (0 for runs from before the option), else 0.95."""
  out_of_view: OutOfView = "ground-truth"
  """How the student acts while the ball is out of the camera's view, as evaluation
  runs it: ground-truth (the paper's protocol) puts the true ball position in place
  of the module's estimate of it, for the latent and the head's aim; none: depth
  only. The loss covers every frame either way."""
  head_aim_offset_deg: float = 0.0
  """How far above the module's ball estimate the head aims the camera (degrees),
  in training and in every later use of the checkpoint: 0 (sessions 1-15) puts the
  ball in the image's centre; 12 puts it about 22 rows below and the ground in view
  to about 2.5 m instead of 1.5 m ahead, where a blocker is seen before the ball
  reaches it (issue 25)."""
  latent_source: LatentSource = "module"
  """Where the deployable policy's latent comes from, in training and in every
  later use of the checkpoint (evaluation, export): module (the paper: the visual
  module's projection) or encoder (the phase-1 encoder on the module's state
  estimate, what the robust fine-tune trained the actor on). The loss is the same
  either way."""
  resume: bool = False
  """Continue phase 2 from its last interval checkpoint."""
  overwrite: bool = False
  """Replace phase 2's existing checkpoints and logs."""
  seed: Annotated[int, NON_NEGATIVE] = 42
  """Seed of the environments and of the visual module's initialisation."""
  save_interval: Annotated[int | None, COUNT] = None
  """Iterations between checkpoints (default: the preset's)."""
  verbose: bool = False
  """Print a line every iteration and the env's manager tables; by default one
  line every 10 iterations, the tables into RUN/phase2/train.log."""


@dataclass(kw_only=True)
class EvalConfig(SimConfig):
  """Evaluate a policy under the paper's protocol."""

  checkpoint: Annotated[Path | None, tyro.conf.Positional, INPUT_FILE] = None
  """A stage checkpoint (privileged) or a distilled one (deployable); omit for
  --policy random or zero."""
  out: Annotated[Path | None, OUTPUT_DIR] = None
  """Output folder; default: an eval/ folder beside the checkpoint."""
  # One flag name for a condition in every command; eval takes several.
  conditions: Annotated[tuple[Condition, ...], tyro.conf.arg(name="condition")] = (
    CONDITIONS
  )
  """One or more of no_obstacle, static, attacker."""
  seeds: Annotated[int, COUNT] = 5
  """Seeds per condition (the paper: 5)."""
  first_seed: Annotated[int, NON_NEGATIVE] = 0
  """First seed: the scenes of seeds K, K+1, ... (above the protocol's 0-4 for
  fresh, held-out scenes)."""
  trials: Annotated[int, COUNT] = 10
  """Trials per seed (the paper: 10)."""
  policy: PolicyKind = "auto"
  """auto (from the checkpoint), privileged, deployable, random, zero, or a
  shipped policy (shipped-privileged, shipped-deployable, shipped-stage3: no
  CHECKPOINT)."""
  out_of_view: OutOfView = "ground-truth"
  """ground-truth (the paper's protocol): while the ball is out of the camera's
  view, the true ball position replaces the deployable policy's estimate of it, and
  only it; none: depth only at every step, stricter than the paper."""
  oracle: tuple[OracleTerm, ...] = ()
  """A perception ablation, not the paper's protocol: these terms of the deployable
  policy's estimate are replaced by the simulator's truth at every frame, and the
  phase-1 encoder maps the estimate to the latent (e.g. --oracle ball_pos ball_vel).
  --oracle none replaces no term: the latent alone comes from the encoder on the
  module's estimate instead of the module, the control for the other runs."""
  command_bend: Annotated[float, NON_NEGATIVE] = 0.0
  """> 0, a planning layer, not the paper: the actor is told the ball-velocity
  command bent to pass this many metres beside the obstacle it believes in while
  that obstacle blocks the ball's way or the ball is this near it (a privileged
  policy: the true obstacle; a deployable one: its module's estimate). 0: the
  paper's straight command."""
  num_envs: Annotated[int, COUNT] = 50
  """Most trials run in parallel (one env per trial)."""
  trajectories: Annotated[int, NON_NEGATIVE] = 3
  """Trials per condition whose top-down trajectories are saved for plots: the
  first ones in seed order, across seeds."""
  video: Annotated[int, NON_NEGATIVE] = 0
  """Write an MP4 of the first N trials per condition."""
  verbose: bool = False
  """Print the env's manager tables; by default they go to OUT/env.log."""


@dataclass
class ReportConfig:
  """Write Tables 1-3 (md, tex, csv), summary.json and plots from an eval folder."""

  eval_dir: Annotated[Path, tyro.conf.Positional, INPUT_OUTPUT_DIR]
  """A folder written by `dribble eval` (trials.jsonl, protocol.json)."""
  strict: Annotated[Path | None, INPUT_DIR] = None
  """A second folder: the same checkpoint evaluated with --out-of-view none, shown
  as labelled "ours, strict" rows beneath the main ones."""


@dataclass
class CurvesConfig:
  """Write learning curves (CSV + PNG per stage) from a run's training logs."""

  run_dir: Annotated[Path, INPUT_DIR]
  """Run directory (walk/, stage0-3/, robust/, phase2/ with tensorboard event files)."""
  out: Annotated[Path | None, OUTPUT_DIR] = None
  """Output folder; default: RUN/curves."""
  compare: Annotated[tuple[Path, ...], INPUT_DIR] = ()
  """Other run directories to set beside --run-dir, stage by stage: smoothed curves
  (compare_<stage>.png) and 50-iteration means (compare_<stage>.md) in the output
  folder."""


@dataclass
class CompareConfig:
  """Rank two evaluations on paired trials (the same condition, seed and trial):
  success, falls and contact per condition, the trials only one policy won, and an
  exact sign test on them."""

  first: Annotated[Path, tyro.conf.Positional, INPUT_DIR]
  """A folder written by `dribble eval` (trials.jsonl, protocol.json)."""
  second: Annotated[Path, tyro.conf.Positional, INPUT_DIR]
  """Another, of the same protocol, scenes and batch size."""
  out: Annotated[Path | None, OUTPUT_FILE] = None
  """Also write the table as markdown to this file."""


@dataclass(kw_only=True)
class WalkCheckConfig(SimConfig):
  """Check a walking-stage checkpoint: fixed heading-frame velocity commands in 5
  directions near forward per speed, fall rate and tracking error, and an MP4 of the
  fastest."""

  checkpoint: Annotated[Path, tyro.conf.Positional, INPUT_FILE]
  """A checkpoint of the walking stage (RUN/walk/model_<it>.pt or final.pt)."""
  out: Annotated[Path | None, OUTPUT_DIR] = None
  """Output folder; default: a walk_check/ folder beside the checkpoint."""
  speeds: Annotated[tuple[float, ...], NON_NEGATIVE] = (0.0, 0.3, 0.6)
  """Commanded speeds in m/s."""
  seconds: Annotated[float, POSITIVE] = 10.0
  """Length of the check; errors count after the first 2 s."""
  video: bool = True
  """Also render walk.mp4 (one env at the fastest speed)."""
  verbose: bool = False
  """Print the env's manager tables; by default they go to OUT/env.log."""


@dataclass(kw_only=True)
class ProbeConfig(SimConfig):
  """Measure how much a policy's actor responds to the obstacle: on a condition's
  scenes, steps with the obstacle within 1.2 m of the robot, the norm of the
  action's change when the obstacle's privileged position moves 0.3 m, when the
  obstacle is set absent, and when the ball moves 0.3 m (issue 25's table)."""

  checkpoint: Annotated[Path | None, tyro.conf.Positional, INPUT_FILE] = None
  """A phase-1 checkpoint, or a distilled one (its frozen actor is probed); omit
  for a shipped --policy."""
  policy: PolicyKind = "auto"
  """auto (from the checkpoint), privileged, deployable, or a shipped policy."""
  condition: Condition = "static"
  """The scenes the actor drives."""
  num_envs: Annotated[int, COUNT] = 16
  """Parallel envs (issue 25's table: 16)."""
  steps: Annotated[int, COUNT] = 150
  """Control steps of 20 ms (issue 25's table: 150)."""
  out: Annotated[Path | None, OUTPUT_FILE] = None
  """Also write the figures as JSON to this file."""
  seed: Annotated[int, NON_NEGATIVE] = 0
  """Seed of the probes' random directions."""
  verbose: bool = False
  """Print the env's manager tables."""


@dataclass(kw_only=True)
class AblateConfig(SimConfig):
  """Evaluate the stage-1, -2 and -3 checkpoints of a run on every condition and
  write Table 4 (success rate per stage and condition)."""

  run_dir: Annotated[Path, INPUT_OUTPUT_DIR]
  """Run directory with stage1-3/final.pt; results go to RUN/ablation."""
  seeds: Annotated[int, COUNT] = 5
  """Seeds per condition (the paper: 5)."""
  trials: Annotated[int, COUNT] = 10
  """Trials per seed (the paper: 10)."""
  num_envs: Annotated[int, COUNT] = 50
  """Most trials run in parallel (one env per trial)."""


@dataclass(kw_only=True)
class PipelineConfig(SimConfig):
  """Everything: stages 0-3, phase 2, evaluation of the deployable policy (the
  paper's protocol into RUN/eval, depth only into RUN/eval_strict), report."""

  run_dir: Annotated[Path | None, OUTPUT_DIR] = None
  """Run directory; default: a fresh timestamped folder under runs/."""
  preset: PresetName = "auto"
  """smoke (CPU, minutes), cpu (a 2-core CPU, days: the walking stage first) or
  paper (GPU scale); auto picks paper on CUDA and smoke otherwise."""
  seeds: Annotated[int | None, COUNT] = None
  """Evaluation seeds (default: 5 at paper scale, 1 at smoke scale)."""
  trials: Annotated[int | None, COUNT] = None
  """Trials per seed (default: 10 at paper scale, 2 at smoke scale)."""


@dataclass
class ExportConfig:
  """Export a run's deployable policy (RUN/phase2/final.pt) and its stage-3
  policy as ONNX, each with a sidecar JSON."""

  run_dir: Annotated[Path, INPUT_PATH]
  """A run directory (or a checkpoint file to export just that one)."""
  out: Annotated[Path | None, OUTPUT_DIR] = None
  """Output folder; default: RUN/export."""


@dataclass(kw_only=True)
class PlayConfig(SimConfig):
  """Watch a policy in mjlab's viewer on one evaluation condition."""

  checkpoint: Annotated[Path | None, tyro.conf.Positional, INPUT_FILE] = None
  """A stage or distilled checkpoint; omit with --policy random or zero."""
  policy: PolicyKind = "auto"
  """auto (from the checkpoint), privileged, deployable, random, zero, or a
  shipped policy (shipped-privileged, shipped-deployable, shipped-stage3: no
  CHECKPOINT)."""
  condition: Condition = "attacker"
  """no_obstacle, static or attacker."""
  num_envs: Annotated[int, COUNT] = 1
  """Environments shown side by side."""
  viewer: ViewerKind = "auto"
  """auto (native with a display, else viser), native or viser."""
  host: str = DEFAULT_HOST
  """Address the viser web viewer listens on. The default, loopback, keeps it on
  this machine: it has no authentication. To watch from another machine, tunnel
  it (`ssh -L 8080:127.0.0.1:8080 user@machine`, then open http://127.0.0.1:8080
  there) rather than pass 0.0.0.0, which opens it to the whole network."""
  port: Annotated[int, PORT] = DEFAULT_PORT
  """Port of the viser web viewer (the next free one if it is taken; 0: any)."""
  num_steps: Annotated[int | None, COUNT] = None
  """Stop after this many steps (default: run until closed)."""


@dataclass(kw_only=True)
class VideoConfig(SimConfig):
  """Render one evaluation trial to MP4 (chase camera, head depth inset)."""

  checkpoint: Annotated[Path | None, tyro.conf.Positional, INPUT_FILE] = None
  """A stage or distilled checkpoint; omit with --policy random or zero."""
  policy: PolicyKind = "auto"
  """auto (from the checkpoint), privileged, deployable, random, zero, or a
  shipped policy (shipped-privileged, shipped-deployable, shipped-stage3: no
  CHECKPOINT)."""
  condition: Condition = "attacker"
  """no_obstacle, static or attacker."""
  seed: Annotated[int, NON_NEGATIVE] = 0
  """Protocol seed of the trial's scene."""
  trial: Annotated[int, NON_NEGATIVE] = 0
  """Trial index within the seed."""
  seconds: Annotated[float, POSITIVE] = 30.0
  """Longest video; it stops earlier when the trial ends."""
  out: Annotated[Path, OUTPUT_DIR] = Path("videos")
  """Output folder of the MP4."""


@dataclass
class BenchConfig:
  """Measure env-steps/s of our tasks on each physics backend side by side, where a
  step's time goes, PPO training throughput and the deployable policy's latency."""

  env_counts: Annotated[list[int], COUNT] = field(default_factory=lambda: [64, 256])
  """Parallel env counts to time each task at."""
  steps: Annotated[int, COUNT] = 20
  """Timed steps per task and env count (after 3 warm-up steps)."""
  sims: list[str] = field(default_factory=lambda: ["warp", "mujoco"])
  """Backends to compare in the same run (warp, mujoco)."""
  tasks: list[str] = field(
    default_factory=lambda: [
      "Dribble-T1-Stage0",
      "Dribble-T1-Stage3",
      "Dribble-T1-Depth",
    ]
  )
  """Registered task ids to time (mjlab's Mjlab-Velocity-Flat-Unitree-G1 works too)."""
  train_envs: Annotated[int | None, COUNT] = None
  """Also time stage-0 PPO training at this many envs on each backend."""
  train_iterations: Annotated[int, COUNT] = 3
  """Timed PPO iterations (after one warm-up iteration)."""
  train_precisions: tuple[UpdatePrecisionName, ...] = ("fp32", "bf16")
  """Precisions of PPO's update to time stage-0 training at, side by side in the
  same run (fp32 is the path of sessions 1-14)."""
  distill_envs: Annotated[int | None, COUNT] = None
  """Also time phase-2 training (depth rollout and TBPTT update) at this many envs
  on each backend, and the visual CNN in both memory layouts."""
  distill_iterations: Annotated[int, COUNT] = 2
  """Timed phase-2 iterations (after one warm-up iteration)."""
  distill_precisions: tuple[CnnPrecisionName, ...] = ("fp32", "bf16")
  """CNN precisions to time phase 2 at, side by side in the same run (fp32 is the
  path of sessions 1-11)."""
  distill_activations: tuple[CnnActivation, ...] = ("elu",)
  """CNN activations to time phase 2 with (``dribble distill --cnn-activation``;
  elu is the path of sessions 1-23)."""
  distill_depth_strides: tuple[int, ...] = (1,)
  """Head-camera strides to time phase 2 at (``dribble distill --depth-stride``;
  1 is the path of sessions 1-17), MuJoCo C only."""
  repeats: Annotated[int, COUNT] = 200
  """Timed policy calls for the latency percentiles."""
  device: str = "auto"
  """auto (CUDA if available), cpu, or a torch device such as cuda:1."""
  out: Annotated[Path | None, OUTPUT_FILE] = None
  """Markdown file to append the table to (default: print only)."""


@dataclass
class ShipConfig:
  """Ship a trained policy with the package: its inference weights (no critic, no
  optimizer state) under models/, listed in models/manifest.json with its stage,
  iterations, samples, training time, backend, sha256 and the command that made
  it, for `--policy shipped-...`."""

  checkpoint: Annotated[Path, tyro.conf.Positional, INPUT_FILE]
  """A privileged checkpoint (shipped-privileged, shipped-stage3) or a distilled
  one (shipped-deployable)."""
  name: ShippedName
  """The name it is loaded by."""
  command: str
  """The command that trained it, recorded in the manifest."""
  notes: str = ""
  """Anything a user should know about it."""
  overwrite: bool = False
  """Replace a policy already shipped under this name."""
  onnx: bool = True
  """Also ship its ONNX export (`dribble export`) and sidecar JSON as
  models/<name>.onnx and .json, with the ONNX file's sha256 in the manifest."""


RobotTransport = Literal["sim", "booster"]


@dataclass
class RobotConfig:
  """Run a shipped deployable policy on a robot: the runtime (onnxruntime, no
  torch) on Booster's SDK, or on a simulated T1 in another process."""

  transport: RobotTransport = "sim"
  """sim: a simulated T1 (MuJoCo C, the protocol's scenes) in its own process over
  loopback; booster: a Booster T1 through Booster's SDK."""
  policy: ShippedName = "shipped-deployable"
  """The shipped policy whose ONNX and sidecar run (models/manifest.json)."""
  onnx: Annotated[Path | None, INPUT_FILE] = None
  """Run this ONNX export instead (its sidecar .json beside it)."""
  conditions: Annotated[tuple[Condition, ...], tyro.conf.arg(name="condition")] = (
    "no_obstacle",
  )
  """sim: the protocol's conditions to play."""
  seeds: Annotated[int, COUNT] = 1
  """sim: seeds per condition."""
  first_seed: Annotated[int, NON_NEGATIVE] = 1000
  """sim: the first seed (default 1000: scenes no decision of this project used)."""
  trials: Annotated[int, COUNT] = 10
  """sim: trials per seed."""
  out: Annotated[Path | None, OUTPUT_DIR] = None
  """Output folder (records as dribble eval writes them, the runtime's log and
  summary); default runs/robot/<transport>."""
  latency_steps: Annotated[int, NON_NEGATIVE] = 0
  """sim: control steps between a reading and its delivery."""
  joint_noise_rad: Annotated[float, NON_NEGATIVE] = 0.0
  """sim: std of the joint encoders' noise."""
  gyro_noise: Annotated[float, NON_NEGATIVE] = 0.0
  """sim: std of the gyro's noise, rad/s."""
  depth_noise: Annotated[float, NON_NEGATIVE] = 0.0
  """sim: relative per-pixel depth noise."""
  odom_drift: Annotated[float, NON_NEGATIVE] = 1.0
  """sim: the odometry's drift, 1 a legged robot's (see docs/deployment.md), 0 none."""
  iface: str = "127.0.0.1"
  """booster: the network interface (or its address) that reaches the robot, e.g.
  eth0."""
  target: tuple[float, float] = (3.0, 0.0)
  """booster: the target in the robot's start frame, m (x ahead, y left)."""
  speed: Annotated[float, POSITIVE] = 0.6
  """booster: the commanded ball speed, m/s (training drew 0.5-0.8)."""
  max_steps: Annotated[int | None, COUNT] = None
  """Stop after this many control steps (50 per second)."""
  dry_run: bool = False
  """booster: compute and log every command, send none (the robot stays as it is)."""
  clamp: bool = True
  """Clamp every joint target into its range; --no-clamp (sim only) measures what
  the clamp changes against training, which never clamped."""
