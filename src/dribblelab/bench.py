"""`dribble bench`: env-steps/s of our tasks against mjlab's own G1 velocity task,
the share of a depth step spent rendering, and the deployable policy's latency.

Every figure comes from one run on the machine at hand, so the ratios compare like
with like; machines here are shared and noisy, so read ratios, not absolutes.
"""

from __future__ import annotations

import contextlib
import functools
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import onnxruntime as ort
import torch
from tensordict import TensorDict

from dribblelab.configs import BenchConfig, DistillConfig
from dribblelab.deploy.export import (
  DEPLOYABLE_INPUTS,
  DEPLOYABLE_OUTPUTS,
  onnx_export,
)
from dribblelab.device import resolve_device
from dribblelab.errors import DribbleError
from dribblelab.files import atomic_append_text
from dribblelab.policy.actor import PRIVILEGED_GROUP, PROPRIO_GROUP
from dribblelab.policy.build import build_actor
from dribblelab.policy.deployable import DeployablePolicy
from dribblelab.policy.visual import (
  FAST_FRAMES_PER_CALL,
  HEAD_DIM,
  HIDDEN_DIM,
  DepthCNN,
  VisualAdaptationModule,
  bf16_matmul_in_hardware,
  resolve_cnn_compute,
)
from dribblelab.robots.t1 import BODY_JOINTS, DEPTH_HEIGHT, DEPTH_WIDTH
from dribblelab.sim import resolve_backend
from dribblelab.sim.env import backend_of, build_env, task_cfg
from dribblelab.sim.mujoco_c import physics_threads
from dribblelab.spec import (
  PRIVILEGED_DIM,
  PROPRIO_DIM,
  CnnActivation,
  CnnPrecisionName,
  UpdatePrecisionName,
)
from dribblelab.tasks.dribble.stages import DEPTH_TASK_ID
from dribblelab.train.distill import (
  DistillTrainer,
  require_depth_stride_on,
  resolve_budget,
)
from dribblelab.train.phase1 import (
  TrainConfig,
  build_vec_env,
  resolve_stage,
  runner_cfg_dict,
)
from dribblelab.train.runner import DribbleRunner

REFERENCE_TASK = "Mjlab-Velocity-Flat-Unitree-G1"
CONTROL_PERIOD_MS = 20.0


PHASES = ("physics", "forward", "reset", "sync", "render")
"""Where an env step's time goes besides mjlab's managers (``managers``: the rest)."""


@dataclass
class BenchResult:
  task: str
  num_envs: int
  sim: str
  steps_per_s: float
  shares: dict[str, float]
  """Fraction of the timed wall clock spent in each of PHASES and in ``managers``."""


def _wrap_timed(obj, name: str, timings: dict[str, float], phase: str) -> None:
  """Time ``obj.name()`` into ``timings[phase]`` (Warp has no timers of its own)."""
  call = getattr(obj, name)

  def timed(*args, **kwargs):
    start = time.perf_counter()
    try:
      return call(*args, **kwargs)
    finally:
      timings[phase] += time.perf_counter() - start

  setattr(obj, name, timed)


def _uncap_torch_threads() -> None:
  """Torch on every core before each measurement, as a fresh process starts: a
  MuJoCo C env built for an earlier one left it at one thread
  (``cap_torch_threads``), which would slow the Warp runs after it."""
  torch.set_num_threads(physics_threads())


def _env_rate(
  task: str, num_envs: int, steps: int, device: str, sim: str
) -> BenchResult:
  """Env-steps per second over ``steps`` zero-action steps, after a warm-up, and
  the share of each phase of the step."""
  _uncap_torch_threads()
  env = build_env(task_cfg(task), num_envs, device, sim)
  try:
    backend = backend_of(env)
    if backend == "mujoco":
      timings = env.sim.timings
    else:
      timings = dict.fromkeys(PHASES, 0.0)
      for name, phase in (
        ("step", "physics"),
        ("forward", "forward"),
        ("reset", "reset"),
        ("sense", "render"),
      ):
        _wrap_timed(env.sim, name, timings, phase)
    env.reset()
    actions = torch.zeros(num_envs, env.action_manager.total_action_dim, device=device)
    for _ in range(3):
      env.step(actions)
    if device.startswith("cuda"):
      torch.cuda.synchronize()
    for phase in timings:
      timings[phase] = 0.0
    start = time.perf_counter()
    for _ in range(steps):
      env.step(actions)
    if device.startswith("cuda"):
      torch.cuda.synchronize()
    wall = time.perf_counter() - start
    shares = {phase: timings.get(phase, 0.0) / wall for phase in PHASES}
    shares["managers"] = max(0.0, 1.0 - sum(shares.values()))
    return BenchResult(task, num_envs, backend, steps * num_envs / wall, shares)
  finally:
    env.close()


def env_throughput(
  env_counts: list[int], steps: int, device: str, sims: list[str], tasks: list[str]
) -> list[BenchResult]:
  results = []
  for n in env_counts:
    for task in tasks:
      for sim in sims:
        result = _env_rate(task, n, steps, device, sim)
        results.append(result)
        print(
          f"[bench] {task:30s} {n:5d} envs  {result.sim:6s} "
          f"{result.steps_per_s:9.1f} env-steps/s",
          flush=True,
        )
  return results


@dataclass
class TrainingRate:
  sim: str
  num_envs: int
  precision: str
  """The update's precision (``fp32`` or ``bf16``, ``train.mixed_precision``)."""
  samples_per_s: float
  collection_s: float
  """Seconds per iteration collecting (env steps and policy inference)."""
  update_s: float
  """Seconds per iteration in PPO's update."""


def training_rate(
  num_envs: int,
  iterations: int,
  device: str,
  sim: str,
  precision: UpdatePrecisionName = "fp32",
) -> TrainingRate:
  """Stage-0 PPO at ``num_envs``: collection and update together, after one
  warm-up iteration, in the configuration `dribble train` uses, the update at
  ``precision``."""
  _uncap_torch_threads()

  with tempfile.TemporaryDirectory() as tmp:
    stage = resolve_stage(
      TrainConfig(
        stage=0,
        run_dir=Path(tmp),
        preset="cpu",
        num_envs=num_envs,
        iterations=iterations + 1,
        device=device,
        sim=sim,  # type: ignore[arg-type]
        save_interval=10_000,
        from_scratch=True,
        update_precision=precision,
      )
    )
    env = build_vec_env("Dribble-T1-Stage0", num_envs, device, 0, sim=stage.sim)
    try:
      runner = DribbleRunner(env, runner_cfg_dict(stage), tmp, device)
      runner.logger_type = None  # type: ignore[attr-defined]
      update_s = {"update": 0.0}
      _wrap_timed(runner.alg, "update", update_s, "update")
      runner.learn(num_learning_iterations=1)
      update_s["update"] = 0.0
      start = time.perf_counter()
      runner.learn(num_learning_iterations=iterations)
      wall = time.perf_counter() - start
    finally:
      env.close()
  samples = iterations * num_envs * stage.num_steps_per_env
  per_it_update = update_s["update"] / iterations
  return TrainingRate(
    stage.sim,
    num_envs,
    stage.update_precision,
    samples / wall,
    wall / iterations - per_it_update,
    per_it_update,
  )


@dataclass
class DistillRate:
  sim: str
  num_envs: int
  precision: str
  """The CNN's precision, frames per call and activation, e.g. ``bf16, 64
  frames/call, elu``."""
  samples_per_s: float
  rollout_s: float
  """Seconds per iteration in the rollout (physics, depth, the module acting)."""
  update_s: float
  """Seconds per iteration in the TBPTT update."""
  acting_s: float
  """Of the rollout: the module and the actor acting, seconds per iteration."""
  render_s: float
  """Of the rollout: rendering the depth frames, seconds per iteration."""
  optimizer_steps: int
  """Optimizer steps per iteration: one per env group of the window."""
  depth_stride: int = 1
  """The head camera's rays, one per stride x stride block of pixels."""


DISTILL_BENCH_STEPS = 32
"""Rollout length (and TBPTT window) of the phase-2 timing: the paper preset's."""
CNN_BENCH_BATCH = 256
"""Frames per call in the CNN layout timing."""


def distill_rate(
  num_envs: int,
  iterations: int,
  device: str,
  sim: str,
  precision: CnnPrecisionName = "fp32",
  depth_stride: int = 1,
  activation: CnnActivation = "elu",
) -> DistillRate:
  """Phase 2 at ``num_envs``: rollout and update as `dribble distill` runs them
  with the CNN at ``precision`` and ``activation`` and the head camera at
  ``depth_stride``, after one warm-up iteration, on a freshly initialised actor and
  visual module (the arithmetic's cost does not depend on the weights; in the
  student-driven half of the episodes what the robot does, and so what the camera
  renders, does)."""
  # The env groups per window of the preset that trains on this device (cpu on a
  # CPU, paper on CUDA), as `dribble distill` splits them.
  preset = "cpu" if torch.device(device).type == "cpu" else "paper"
  budget = resolve_budget(DistillConfig(preset=preset, num_envs=num_envs), device)
  _uncap_torch_threads()
  env = build_vec_env(
    DEPTH_TASK_ID, num_envs, device, 0, sim=sim, depth_stride=depth_stride
  ).unwrapped
  try:
    actor = build_actor(
      env.observation_manager.compute(), env.action_manager.total_action_dim
    ).to(device)
    actor.requires_grad_(False)
    visual = VisualAdaptationModule(activation).to(device)
    compute = resolve_cnn_compute(precision, device)
    visual.cnn.set_compute(*compute)
    trainer = DistillTrainer(
      DistillConfig(),
      env,
      actor.eval(),
      visual,
      torch.optim.Adam(visual.parameters(), lr=5e-4),
      DISTILL_BENCH_STEPS,
      DISTILL_BENCH_STEPS,
      budget.num_mini_batches,
      networks_on_all_cores=sim == "mujoco",
    )
    timings = {"rollout": 0.0, "update": 0.0, "acting": 0.0, "render": 0.0}
    _wrap_timed(trainer, "rollout", timings, "rollout")
    _wrap_timed(trainer.alg, "update", timings, "update")
    _wrap_timed(trainer.alg, "act", timings, "acting")
    # MuJoCo C times its own phases; Warp renders in sense(), timed from outside.
    render_timings = env.sim.timings if backend_of(env) == "mujoco" else timings
    if render_timings is timings:
      _wrap_timed(env.sim, "sense", timings, "render")
    obs, _ = env.reset()
    obs = TensorDict(obs, batch_size=[env.num_envs])
    _, obs = trainer.iteration(obs, mix=0.5)
    timings.update(dict.fromkeys(timings, 0.0))
    render_timings["render"] = 0.0
    start = time.perf_counter()
    for _ in range(iterations):
      _, obs = trainer.iteration(obs, mix=0.5)
    wall = time.perf_counter() - start
  finally:
    env.close()
  samples = iterations * num_envs * DISTILL_BENCH_STEPS
  return DistillRate(
    sim,
    num_envs,
    f"{_compute_text(*compute)}, {activation}",
    samples / wall,
    timings["rollout"] / iterations,
    timings["update"] / iterations,
    timings["acting"] / iterations,
    render_timings["render"] / iterations,
    budget.num_mini_batches,
    depth_stride,
  )


def _compute_text(precision: str, frames_per_call: int | None) -> str:
  """How the CNN computed, for the table: e.g. ``bf16, 64 frames/call``."""
  if frames_per_call is None:
    return f"{precision}, the batch in one call"
  return f"{precision}, {frames_per_call} frames/call"


@contextlib.contextmanager
def _torch_on_every_core() -> Iterator[None]:
  """Torch on every core inside, then back to the threads it had (a MuJoCo C env
  built earlier leaves it at one)."""
  threads = torch.get_num_threads()
  torch.set_num_threads(physics_threads())
  try:
    yield
  finally:
    torch.set_num_threads(threads)


def cnn_layouts(batch: int, repeats: int = 3) -> dict[str, tuple[float, float]]:
  """Milliseconds per frame of the visual module's CNN, forward and forward plus
  backward, on a batch of depth frames: in torch's default (contiguous) layout
  and in channels-last (the layout the module runs in) at fp32, and channels-last
  at bf16 as phase 2's fast path runs it, on every core."""
  with _torch_on_every_core():
    frames = torch.rand(batch, 1, DEPTH_HEIGHT, DEPTH_WIDTH)
    results = {}
    variants = (
      ("contiguous, fp32", torch.contiguous_format, ("fp32", None)),
      ("channels-last, fp32", torch.channels_last, ("fp32", None)),
      ("channels-last, bf16", torch.channels_last, ("bf16", None)),
      (
        f"channels-last, bf16, {FAST_FRAMES_PER_CALL} frames/call",
        torch.channels_last,
        ("bf16", FAST_FRAMES_PER_CALL),
      ),
    )
    for name, layout, compute in variants:
      cnn = DepthCNN().to(memory_format=layout).set_compute(*compute)
      x = frames.contiguous(memory_format=layout)
      if layout is torch.channels_last:
        forward = functools.partial(cnn, x)
      else:

        def forward(cnn=cnn, x=x) -> torch.Tensor:
          # Past DepthCNN.forward, which would put the frames in channels-last.
          return cnn.head(cnn.conv(x))

      def forward_backward(cnn=cnn, forward=forward) -> None:
        cnn.zero_grad()
        forward().sum().backward()

      with torch.no_grad():
        fwd = _ms_per_call(forward, repeats) / batch
      both = _ms_per_call(forward_backward, repeats) / batch
      results[name] = (fwd, both)
  return results


def _ms_per_call(fn, repeats: int) -> float:
  fn()  # warm-up: oneDNN picks its kernels on the first call
  start = time.perf_counter()
  for _ in range(repeats):
    fn()
  return (time.perf_counter() - start) / repeats * 1e3


def policy_latency(repeats: int) -> dict[str, tuple[float, float]]:
  """Median and p99 milliseconds of one deployable step at batch 1, one thread,
  in PyTorch and in onnxruntime (a freshly initialised network: latency does not
  depend on the weights)."""
  torch.set_num_threads(1)
  obs = {
    PROPRIO_GROUP: torch.zeros(1, PROPRIO_DIM),
    PRIVILEGED_GROUP: torch.zeros(1, PRIVILEGED_DIM),
  }
  actor = build_actor(obs, len(BODY_JOINTS))
  policy = DeployablePolicy(VisualAdaptationModule(), actor)
  inputs = (
    torch.zeros(1, PROPRIO_DIM),
    torch.zeros(1, HEAD_DIM),
    torch.rand(1, 1, DEPTH_HEIGHT, DEPTH_WIDTH),
    torch.zeros(1, HIDDEN_DIM),
  )

  def timed(fn) -> tuple[float, float]:
    for _ in range(5):
      fn()
    samples = []
    for _ in range(repeats):
      start = time.perf_counter()
      fn()
      samples.append((time.perf_counter() - start) * 1e3)
    samples.sort()
    return statistics.median(samples), samples[
      min(len(samples) - 1, int(0.99 * len(samples)))
    ]

  with torch.no_grad():
    torch_ms = timed(lambda: policy(*inputs))
  with tempfile.TemporaryDirectory() as tmp:
    path = Path(tmp) / "policy.onnx"
    onnx_export(policy, inputs, path, DEPLOYABLE_INPUTS, DEPLOYABLE_OUTPUTS)
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    session = ort.InferenceSession(
      str(path), options, providers=["CPUExecutionProvider"]
    )
    feed = {name: t.numpy() for name, t in zip(DEPLOYABLE_INPUTS, inputs, strict=True)}
    ort_ms = timed(lambda: session.run(None, feed))
  return {"pytorch": torch_ms, "onnxruntime": ort_ms}


SPEED_MATRIX_SIZE = 1024
"""Side of the square matrices whose product gauges the machine's speed."""


@dataclass(frozen=True)
class MachineSpeed:
  """GFLOP/s of a matrix product on every core, fp32 and bf16 (None where the CPU
  does not multiply bf16 in hardware or the device is a GPU)."""

  fp32: float
  bf16: float | None


def machine_speed(device: str, repeats: int = 5) -> MachineSpeed:
  """The machine's speed now, measured the same way at the start and the end of
  a benchmark: shared machines change speed by 2x within minutes (session 19,
  docs/benchmarks.md), and a ratio between two runs holds only where both ran at
  one speed. Best of ``repeats`` products, after a warm-up."""
  on_cpu = torch.device(device).type == "cpu"
  dtypes = [torch.float32] + (
    [torch.bfloat16] if on_cpu and bf16_matmul_in_hardware() else []
  )
  with _torch_on_every_core():
    rates = {}
    for dtype in dtypes:
      a = torch.randn(SPEED_MATRIX_SIZE, SPEED_MATRIX_SIZE, dtype=dtype, device=device)

      def product(a: torch.Tensor = a) -> None:
        a @ a
        if not on_cpu:
          torch.cuda.synchronize(a.device)

      best_ms = min(_ms_per_call(product, 1) for _ in range(repeats))
      rates[dtype] = 2 * SPEED_MATRIX_SIZE**3 / (best_ms / 1e3) / 1e9
  return MachineSpeed(rates[torch.float32], rates.get(torch.bfloat16))


def _speed_text(speed: MachineSpeed) -> str:
  bf16 = f", bf16 {speed.bf16:.0f}" if speed.bf16 is not None else ""
  return f"fp32 {speed.fp32:.0f}{bf16} GFLOP/s"


def machine() -> str:
  cpu = platform.processor() or platform.machine()
  gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"

  return f"{platform.system()} {cpu}, {os.cpu_count()} cores, {gpu}, torch {torch.__version__}"


def _share_text(shares: dict[str, float]) -> str:
  parts = [f"{k} {100 * v:.0f}%" for k, v in shares.items() if v >= 0.005]
  return ", ".join(parts)


def render_markdown(
  results: list[BenchResult],
  training: list[TrainingRate],
  latency: dict[str, tuple[float, float]],
  command: str,
  device: str,
  distilling: list[DistillRate] | None = None,
  layouts: dict[str, tuple[float, float]] | None = None,
  speeds: tuple[MachineSpeed, MachineSpeed] | None = None,
) -> str:
  by = {(r.task, r.num_envs, r.sim): r for r in results}
  rows = sorted({(r.task, r.num_envs) for r in results}, key=lambda k: (k[1], k[0]))
  lines = [
    f"### `{command}`",
    "",
    f"Machine: {machine()}; env device: {device}. Measured {time.strftime('%Y-%m-%d')}.",
    "",
  ]
  if speeds is not None:
    lines += [
      f"Machine speed ({SPEED_MATRIX_SIZE}-cube matrix product on every core), "
      f"at the start: {_speed_text(speeds[0])}; at the end: "
      f"{_speed_text(speeds[1])}. Compare rates between runs only where these agree.",
      "",
    ]
  lines += [
    "| task | envs | Warp [env-steps/s] | MuJoCo C [env-steps/s] | C / Warp "
    "| where the C step's time goes | where the Warp step's time goes |",
    "|:--|--:|--:|--:|--:|:--|:--|",
  ]
  for task, n in rows:
    warp, c = by.get((task, n, "warp")), by.get((task, n, "mujoco"))
    ratio = f"{c.steps_per_s / warp.steps_per_s:.1f}x" if warp and c else "-"
    lines.append(
      f"| {task} | {n} | {warp.steps_per_s:.0f} | "
      if warp
      else f"| {task} | {n} | - | "
    )
    lines[-1] += (
      f"{c.steps_per_s:.0f} | {ratio} | {_share_text(c.shares)} | "
      if c
      else f"- | {ratio} | - | "
    )
    lines[-1] += f"{_share_text(warp.shares)} |" if warp else "- |"
  if training:
    lines += [
      "",
      "Training throughput, stage-0 PPO (rsl_rl, 24 steps/env, 5 epochs x 4 "
      "minibatches), collection and update together:",
      "",
      "| backend | envs | update | samples/s | collection [s/it] | update [s/it] "
      "| samples/s against the first row |",
      "|:--|--:|:--|--:|--:|--:|--:|",
    ]
    for t in training:
      lines.append(
        f"| {t.sim} | {t.num_envs} | {t.precision} | {t.samples_per_s:.0f} "
        f"| {t.collection_s:.2f} | {t.update_s:.2f} "
        f"| {t.samples_per_s / training[0].samples_per_s:.2f}x |"
      )
  if distilling:
    lines += [
      "",
      f"Training throughput, phase 2 ({DISTILL_BENCH_STEPS} steps/env, TBPTT over "
      f"{DISTILL_BENCH_STEPS} frames, the envs split into groups as the device's "
      "preset splits them, one optimizer step each), rollout and update together:",
      "",
      "| backend | envs | CNN | depth stride | optimizer steps/it | samples/s "
      "| rollout [s/it] "
      "| update [s/it] | of the rollout: acting [s/it] | of the rollout: rendering "
      "[s/it] | samples/s against the first row |",
      "|:--|--:|:--|--:|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for d in distilling:
      lines.append(
        f"| {d.sim} | {d.num_envs} | {d.precision} | {d.depth_stride} "
        f"| {d.optimizer_steps} "
        # Three decimals: at a test's few envs the parts of the rollout take ms.
        f"| {d.samples_per_s:.0f} | {d.rollout_s:.3f} | {d.update_s:.3f} "
        f"| {d.acting_s:.3f} | {d.render_s:.3f} "
        f"| {d.samples_per_s / distilling[0].samples_per_s:.2f}x |"
      )
  if layouts:
    lines += [
      "",
      f"The visual module's CNN per {DEPTH_HEIGHT}x{DEPTH_WIDTH} depth frame (batch of "
      f"{CNN_BENCH_BATCH}, every core):",
      "",
      "| layout, precision | forward [ms/frame] | forward + backward [ms/frame] |",
      "|:--|--:|--:|",
    ]
    for name, (fwd, both) in layouts.items():
      lines.append(f"| {name} | {fwd:.2f} | {both:.2f} |")
  lines += [
    "",
    "Deployable policy (visual module + actor), batch 1, one thread, CPU:",
    "",
    "| runtime | median [ms] | p99 [ms] | share of the 20 ms control period (median) |",
    "|:--|--:|--:|--:|",
  ]
  for name, (median, p99) in latency.items():
    lines.append(
      f"| {name} | {median:.2f} | {p99:.2f} | {100 * median / CONTROL_PERIOD_MS:.1f}% |"
    )
  return "\n".join(lines) + "\n"


def bench(cfg: BenchConfig) -> str:
  """Measure what ``cfg`` asks for; returns the Markdown (also printed, and
  appended to ``cfg.out`` if given)."""
  env_counts, steps, repeats, out = cfg.env_counts, cfg.steps, cfg.repeats, cfg.out
  sims, tasks = cfg.sims, cfg.tasks
  train_envs, train_iterations = cfg.train_envs, cfg.train_iterations
  distill_envs, distill_iterations = cfg.distill_envs, cfg.distill_iterations
  precisions, strides = cfg.distill_precisions, cfg.distill_depth_strides
  activations = cfg.distill_activations
  if not env_counts or min(env_counts) <= 0 or steps <= 0 or repeats <= 0:
    raise DribbleError("--env-counts, --steps and --repeats must all be positive.")
  if train_envs is not None and (train_envs <= 0 or train_iterations <= 0):
    raise DribbleError("--train-envs and --train-iterations must be positive.")
  if distill_envs is not None and (distill_envs <= 0 or distill_iterations <= 0):
    raise DribbleError("--distill-envs and --distill-iterations must be positive.")
  device = resolve_device(cfg.device)
  sims = [resolve_backend(sim, device) for sim in sims]
  if distill_envs is not None:
    for sim in sims:
      for stride in strides:
        require_depth_stride_on(stride, sim)
  command = (
    f"dribble bench --env-counts {' '.join(map(str, env_counts))} --steps {steps} "
    f"--sims {' '.join(sims)} --tasks {' '.join(tasks)}"
  )
  if train_envs is not None:
    command += (
      f" --train-envs {train_envs} --train-iterations {train_iterations}"
      f" --train-precisions {' '.join(cfg.train_precisions)}"
    )
  if distill_envs is not None:
    command += (
      f" --distill-envs {distill_envs} --distill-iterations {distill_iterations}"
      f" --distill-precisions {' '.join(precisions)}"
      f" --distill-depth-strides {' '.join(map(str, strides))}"
      f" --distill-activations {' '.join(activations)}"
    )
  speed_at_start = machine_speed(device)
  results = env_throughput(env_counts, steps, device, sims, tasks)
  training = [
    training_rate(train_envs, train_iterations, device, sim, precision)
    for sim in (sims if train_envs is not None else [])
    for precision in cfg.train_precisions
  ]
  distilling = [
    distill_rate(
      distill_envs, distill_iterations, device, sim, precision, stride, activation
    )
    for sim in (sims if distill_envs is not None else [])
    for stride in strides
    for precision in precisions
    for activation in activations
  ]
  layouts = cnn_layouts(CNN_BENCH_BATCH) if distill_envs is not None else None
  latency = policy_latency(repeats)
  speeds = (speed_at_start, machine_speed(device))
  text = render_markdown(
    results, training, latency, command, device, distilling, layouts, speeds
  )
  print(text)
  if out is not None:
    atomic_append_text(out, "\n" + text)
  return text
