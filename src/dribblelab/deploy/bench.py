"""`dribble bench`: env-steps/s of our tasks against mjlab's own G1 velocity task,
the share of a depth step spent rendering, and the deployable policy's latency.

Every figure comes from one run on the machine at hand, so the ratios compare like
with like; machines here are shared and noisy, so read ratios, not absolutes.
"""

from __future__ import annotations

import platform
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import torch

REFERENCE_TASK = "Mjlab-Velocity-Flat-Unitree-G1"
CONTROL_PERIOD_MS = 20.0


@dataclass
class BenchResult:
  task: str
  num_envs: int
  steps_per_s: float


def _env_rate(task: str, num_envs: int, steps: int, device: str) -> float:
  """Env-steps per second over ``steps`` zero-action steps, after a warm-up."""
  import mjlab.tasks  # noqa: F401
  from mjlab.envs import ManagerBasedRlEnv
  from mjlab.tasks.registry import load_env_cfg

  cfg = load_env_cfg(task)
  cfg.scene.num_envs = num_envs
  env = ManagerBasedRlEnv(cfg, device=device)
  try:
    env.reset()
    actions = torch.zeros(num_envs, env.action_manager.total_action_dim, device=device)
    for _ in range(3):
      env.step(actions)
    if device.startswith("cuda"):
      torch.cuda.synchronize()
    start = time.perf_counter()
    for _ in range(steps):
      env.step(actions)
    if device.startswith("cuda"):
      torch.cuda.synchronize()
    return steps * num_envs / (time.perf_counter() - start)
  finally:
    env.close()


def env_throughput(env_counts: list[int], steps: int, device: str) -> list[BenchResult]:
  from dribblelab.tasks.dribble.stages import DEPTH_TASK_ID, stage_task_id

  results = []
  for n in env_counts:
    for task in (REFERENCE_TASK, stage_task_id(3), DEPTH_TASK_ID):
      results.append(BenchResult(task, n, _env_rate(task, n, steps, device)))
      print(
        f"[bench] {task:34s} {n:6d} envs  {results[-1].steps_per_s:10.1f} env-steps/s"
      )
  return results


def policy_latency(repeats: int) -> dict[str, tuple[float, float]]:
  """Median and p99 milliseconds of one deployable step at batch 1, one thread,
  in PyTorch and in onnxruntime (a freshly initialised network: latency does not
  depend on the weights)."""
  import tempfile

  import onnxruntime as ort

  from dribblelab.deploy.export import (
    DEPLOYABLE_INPUTS,
    DEPLOYABLE_OUTPUTS,
    _onnx_export,
  )
  from dribblelab.policy.deployable import DeployablePolicy
  from dribblelab.policy.visual import VisualAdaptationModule
  from dribblelab.train.phase1 import build_actor

  torch.set_num_threads(1)
  obs = {"actor": torch.zeros(1, 73), "privileged": torch.zeros(1, 11)}
  policy = DeployablePolicy(VisualAdaptationModule(), build_actor(obs, 21))
  inputs = (torch.zeros(1, 73), torch.rand(1, 1, 108, 192), torch.zeros(1, 256))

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
    _onnx_export(policy, inputs, path, DEPLOYABLE_INPUTS, DEPLOYABLE_OUTPUTS)
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    session = ort.InferenceSession(
      str(path), options, providers=["CPUExecutionProvider"]
    )
    feed = {name: t.numpy() for name, t in zip(DEPLOYABLE_INPUTS, inputs, strict=True)}
    ort_ms = timed(lambda: session.run(None, feed))
  return {"pytorch": torch_ms, "onnxruntime": ort_ms}


def machine() -> str:
  cpu = platform.processor() or platform.machine()
  gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
  import os

  return f"{platform.system()} {cpu}, {os.cpu_count()} cores, {gpu}, torch {torch.__version__}"


def render_markdown(
  results: list[BenchResult],
  latency: dict[str, tuple[float, float]],
  command: str,
  device: str,
) -> str:
  from dribblelab.tasks.dribble.stages import DEPTH_TASK_ID, stage_task_id

  by = {(r.task, r.num_envs): r.steps_per_s for r in results}
  counts = sorted({r.num_envs for r in results})
  lines = [
    f"### `{command}`",
    "",
    f"Machine: {machine()}; env device: {device}. Measured {time.strftime('%Y-%m-%d')}.",
    "",
    "| envs | G1 velocity (ref) [steps/s] | Stage3 [steps/s] | Stage3 / ref | Depth [steps/s] "
    "| Depth / ref | render share of a depth step |",
    "|--:|--:|--:|--:|--:|--:|--:|",
  ]
  for n in counts:
    ref, priv, depth = (
      by[(REFERENCE_TASK, n)],
      by[(stage_task_id(3), n)],
      by[(DEPTH_TASK_ID, n)],
    )
    # The depth task is Stage3 plus the camera, so the extra time per step is the render.
    render_share = max(0.0, 1.0 - depth / priv)
    lines.append(
      f"| {n} | {ref:.1f} | {priv:.1f} | {priv / ref:.2f} | {depth:.1f} | {depth / ref:.2f} "
      f"| {100 * render_share:.0f}% |"
    )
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


def bench(
  env_counts: list[int], steps: int, repeats: int, device: str, out: Path | None
) -> str:
  from dribblelab.train.checkpoints import DribbleError
  from dribblelab.train.phase1 import resolve_device

  if not env_counts or min(env_counts) <= 0 or steps <= 0 or repeats <= 0:
    raise DribbleError("--env-counts, --steps and --repeats must all be positive.")
  device = resolve_device(device)
  command = (
    f"dribble bench --env-counts {' '.join(map(str, env_counts))} --steps {steps}"
  )
  results = env_throughput(env_counts, steps, device)
  latency = policy_latency(repeats)
  text = render_markdown(results, latency, command, device)
  print(text)
  if out is not None:
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("a") as f:
      f.write("\n" + text)
  return text
