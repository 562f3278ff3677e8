"""Deployment: ONNX parity, the sidecar, videos, the viewer, the benchmark."""

from __future__ import annotations

import json
import re
import socket

import imageio.v2 as imageio
import numpy as np
import onnxruntime as ort
import pytest
import torch

from dribblelab.checkpoints import load_checkpoint
from dribblelab.cli import main
from dribblelab.configs import BenchConfig, PlayConfig
from dribblelab.deploy.export import (
  DEPLOYABLE_INPUTS,
  DEPLOYABLE_OUTPUTS,
  ExportConfig,
  export,
  onnx_export,
)
from dribblelab.errors import DribbleError
from dribblelab.policy.deployable import DeployablePolicy
from dribblelab.policy.visual import VisualAdaptationModule, bf16_matmul_in_hardware
from dribblelab.robots import t1

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def exported(distilled_run, tmp_path_factory):
  out = tmp_path_factory.mktemp("export")
  export(ExportConfig(run_dir=distilled_run, out=out))
  return out


def _distilled_parts(distilled_run):
  """The distilled run's visual module and frozen actor, on the CPU."""
  from conftest import build_env

  from dribblelab.policy.build import actor_from_checkpoint, load_visual

  path = distilled_run / "phase2" / "final.pt"
  data = load_checkpoint(path)
  env = build_env("Dribble-T1-Eval-Attacker", num_envs=1)
  try:
    actor = actor_from_checkpoint(data, env, path)
  finally:
    env.close()
  return load_visual(data, path, "cpu"), actor


def _torch_deployable(distilled_run):
  return DeployablePolicy(*_distilled_parts(distilled_run))


def test_onnx_matches_pytorch_over_a_recurrent_rollout(distilled_run, exported):
  policy = _torch_deployable(distilled_run)
  session = ort.InferenceSession(
    str(exported / "deployable.onnx"), providers=["CPUExecutionProvider"]
  )
  generator = torch.Generator().manual_seed(0)
  hidden_torch = torch.zeros(1, 256)
  hidden_onnx = np.zeros((1, 256), dtype=np.float32)
  worst = 0.0
  for _ in range(100):
    proprio = torch.randn(1, 73, generator=generator)
    head = torch.rand(1, 2, generator=generator) - 0.5
    depth = torch.rand(1, 1, 108, 192, generator=generator)
    with torch.no_grad():
      expected = policy(proprio, head, depth, hidden_torch)
    feed = {"proprio": proprio, "head_joint_pos": head, "depth": depth}
    got = session.run(
      None, {**{k: v.numpy() for k, v in feed.items()}, "hidden": hidden_onnx}
    )
    for e, g in zip(expected, got, strict=True):
      worst = max(worst, float(np.abs(e.numpy() - g).max()))
    hidden_torch, hidden_onnx = expected[1], got[1]
  assert worst < 1e-4, worst
  assert [i.name for i in session.get_inputs()] == list(DEPLOYABLE_INPUTS)


def _one_frame(seed: int) -> tuple[torch.Tensor, ...]:
  """The deployable graph's inputs for one random frame: proprioception, head
  angles, depth and a zero recurrent state."""
  generator = torch.Generator().manual_seed(seed)
  return (
    torch.randn(1, 73, generator=generator),
    torch.rand(1, 2, generator=generator) - 0.5,
    torch.rand(1, 1, 108, 192, generator=generator),
    torch.zeros(1, 256),
  )


def _assert_onnx_runs_alike(policy, inputs, expected_outputs, path) -> None:
  """Export ``policy`` to ``path`` and check that ONNX Runtime gives its outputs."""
  onnx_export(policy, inputs, path, DEPLOYABLE_INPUTS, DEPLOYABLE_OUTPUTS)
  session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
  feed = dict(zip(DEPLOYABLE_INPUTS, (x.numpy() for x in inputs), strict=True))
  for expected, onnx in zip(expected_outputs, session.run(None, feed), strict=True):
    np.testing.assert_allclose(onnx, expected.numpy(), atol=1e-4, rtol=0)


def test_a_relu_modules_export_runs_relu_as_its_checkpoint_says(
  distilled_run, exported, tmp_path
):
  """Activations hold no weights: the export must build the module with the
  activation its phase 2 recorded, or the robot would run another network."""
  import onnx

  from dribblelab.checkpoints import atomic_save
  from dribblelab.deploy.export import export_checkpoint

  visual, actor = _distilled_parts(distilled_run)
  data = load_checkpoint(distilled_run / "phase2" / "final.pt")
  data["infos"]["dribblelab"]["config"]["cnn_activation"] = "relu"
  path = tmp_path / "relu.pt"
  atomic_save(data, path)
  onnx_path = export_checkpoint(path, tmp_path / "out")[0]

  def ops(path) -> list[str]:
    return [node.op_type for node in onnx.load(str(path)).graph.node]

  # The CNN's five ELUs became ReLUs; the projection's and the actor's stay ELUs.
  elu_ops, relu_ops = ops(exported / "deployable.onnx"), ops(onnx_path)
  assert elu_ops.count("Relu") == 0 and relu_ops.count("Relu") == 5
  assert relu_ops.count("Elu") == elu_ops.count("Elu") - 5 > 0
  relu_visual = VisualAdaptationModule("relu")
  relu_visual.load_state_dict(visual.state_dict())
  relu = DeployablePolicy(relu_visual, actor)
  inputs = _one_frame(seed=2)
  session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
  feed = dict(zip(DEPLOYABLE_INPUTS, (x.numpy() for x in inputs), strict=True))
  with torch.no_grad():
    expected = relu(*inputs)
  for want, got in zip(expected, session.run(None, feed), strict=True):
    np.testing.assert_allclose(got, want.numpy(), atol=1e-4, rtol=0)


def test_encoder_latent_source_exports_the_encoder_on_the_estimate(
  distilled_run, tmp_path
):
  """With latent source ``encoder`` the exported graph maps the module's estimate
  through the phase-1 encoder, as evaluation does, and ONNX runs it alike."""
  from dribblelab.policy.visual import privileged_estimate

  visual, actor = _distilled_parts(distilled_run)
  policy = DeployablePolicy(visual, actor, "encoder")
  inputs = _one_frame(seed=1)
  with torch.no_grad():
    got = policy(*inputs)
    out = visual.step(inputs[2], inputs[1], inputs[3])
    z = actor.encode(privileged_estimate(out))
    torch.testing.assert_close(got[0], actor.mlp(actor.actor_input(inputs[0], z)))
    assert not torch.allclose(got[0], DeployablePolicy(visual, actor)(*inputs)[0])
  _assert_onnx_runs_alike(policy, inputs, got, tmp_path / "encoder.onnx")


def test_a_bending_actor_bends_around_the_modules_estimate_in_the_exported_graph(
  distilled_run, tmp_path
):
  """The ``bent`` variant deployed: the graph bends the command around the
  obstacle of the module's own estimate (never a true one: it has none), as
  evaluation does, and ONNX runs it alike."""
  from dribblelab.policy.command_bend import bent_proprio
  from dribblelab.policy.visual import privileged_estimate
  from dribblelab.spec import BALL_COMMAND

  visual, actor = _distilled_parts(distilled_run)
  with torch.no_grad():  # a module that sees the ball ahead and a blocker beyond it
    visual.presence_head.weight.zero_()
    visual.presence_head.bias.fill_(10.0)
    for name, value in (("ball_pos", (0.4, 0.0, 0.1)), ("obstacle_pos", (1.2, 0.1))):
      visual.aux_heads[name].weight.zero_()
      visual.aux_heads[name].bias.copy_(torch.tensor(value))
  actor.set_command_bend(0.9, 0.9)
  policy = DeployablePolicy(visual, actor, "encoder")
  inputs = _one_frame(seed=2)
  inputs[0][:, BALL_COMMAND] = torch.tensor([0.6, 0.0])
  with torch.no_grad():
    got = policy(*inputs)
    estimate = privileged_estimate(visual.step(inputs[2], inputs[1], inputs[3]))
    told = bent_proprio(inputs[0], estimate, 0.9, 0.9)
    assert not torch.allclose(told[:, BALL_COMMAND], inputs[0][:, BALL_COMMAND])
    z = actor.encode(estimate)
    torch.testing.assert_close(got[0], actor.mlp(actor.actor_input(told, z)))
    actor.set_command_bend(0.0, 0.0)
    assert not torch.allclose(
      got[0], DeployablePolicy(visual, actor, "encoder")(*inputs)[0]
    )
  _assert_onnx_runs_alike(policy, inputs, got, tmp_path / "bending.onnx")


def test_privileged_onnx_matches_the_actor(distilled_run, exported):
  from conftest import build_env

  from dribblelab.policy.build import actor_from_checkpoint

  path = distilled_run / "stage3" / "final.pt"
  env = build_env("Dribble-T1-Eval-Static", num_envs=1)
  try:
    actor = actor_from_checkpoint(load_checkpoint(path), env, path)
  finally:
    env.close()
  session = ort.InferenceSession(
    str(exported / "privileged.onnx"), providers=["CPUExecutionProvider"]
  )
  proprio, privileged = torch.randn(4, 73), torch.randn(4, 11)
  for i in range(4):
    (got,) = session.run(
      None,
      {
        "proprio": proprio[i : i + 1].numpy(),
        "privileged": privileged[i : i + 1].numpy(),
      },
    )
    with torch.no_grad():
      expected = actor.action_mean(
        proprio[i : i + 1], actor.encode(privileged[i : i + 1])
      )
    np.testing.assert_allclose(got, expected.numpy(), atol=1e-5)


def test_sidecar_round_trips_and_matches_the_env(exported):
  from conftest import build_env

  text = (exported / "deployable.json").read_text()
  meta = json.loads(text)
  assert json.loads(json.dumps(meta)) == meta
  env = build_env("Dribble-T1-Eval-Attacker", num_envs=1)
  try:
    robot = env.scene["robot"]
    assert meta["joints"]["order"] == list(robot.joint_names)
    assert meta["control"]["action_joints"] == list(
      env.action_manager.get_term("joint_pos")._target_names
    )
    assert meta["control"]["rate_hz"] == pytest.approx(1 / env.step_dt)
    assert (
      meta["observation"]["proprio_dim"]
      == env.observation_manager.group_obs_dim["actor"][0]
    )
    for name, (kp, kd, limit) in t1.joint_gains().items():
      gains = meta["joints"]["pd_gains"][name]
      assert gains["kp"] == pytest.approx(kp) and gains["kd"] == pytest.approx(kd)
      assert gains["torque_limit"] == pytest.approx(limit)
    default = dict(
      zip(robot.joint_names, robot.data.default_joint_pos[0].tolist(), strict=True)
    )
    assert meta["joints"]["default_pos_rad"] == pytest.approx(default)
  finally:
    env.close()
  assert meta["depth"]["height"] == 108 and meta["depth"]["width"] == 192
  assert meta["onnx"]["inputs"] == list(DEPLOYABLE_INPUTS)
  head = meta["control"]["head_controller"]
  assert "ball_visible" in head["aim"] and head["search"]["period_s"] > 0
  assert len(head["pivot_in_trunk_m"]) == 3


def test_video_is_a_valid_mp4_with_one_frame_per_step(tmp_path):
  out = tmp_path / "videos"
  argv = [
    "video",
    "--policy",
    "zero",
    "--condition",
    "static",
    "--seconds",
    "1.0",
    "--out",
    str(out),
  ]
  assert main(argv + ["--device", "cpu"]) == 0
  (path,) = out.glob("*.mp4")
  assert (
    path.name == "static_s0_t0_unfinished.mp4"
  )  # the robot has not fallen yet at 1 s
  reader = imageio.get_reader(path)
  assert reader.count_frames() == 50  # 1 s at the 50 Hz control rate
  assert reader.get_data(0).shape == (240, 320, 3)


def test_eval_video_names_the_outcome(tmp_path):
  out = tmp_path / "eval"
  argv = [
    "eval",
    "--policy",
    "zero",
    "--condition",
    "no_obstacle",
    "--seeds",
    "1",
    "--trials",
    "2",
  ]
  assert main(argv + ["--video", "1", "--out", str(out), "--device", "cpu"]) == 0
  (path,) = (out / "videos").glob("*.mp4")  # the first trial only
  records = [
    json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()
  ]
  assert sorted(r["trial"] for r in records) == [0, 1]
  (filmed,) = [r for r in records if r["trial"] == 0]
  assert path.name == f"no_obstacle_s0_t0_{filmed['outcome']}.mp4"
  assert imageio.get_reader(path).count_frames() == round(filmed["episode_time_s"] * 50)


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def test_play_starts_the_headless_viser_viewer(monkeypatch):
  from dribblelab.deploy import play as play_module

  servers, actions = [], []
  start, act = play_module.start_viser_server, play_module.ViewerPolicy.__call__

  def spy_start(host, port):
    servers.append(start(host, port))
    return servers[-1]

  def spy_act(self, obs):
    actions.append(act(self, obs))
    return actions[-1]

  monkeypatch.setattr(play_module, "start_viser_server", spy_start)
  monkeypatch.setattr(play_module.ViewerPolicy, "__call__", spy_act)
  port = _free_port()
  play_module.play(
    PlayConfig(
      policy="zero",
      condition="static",
      viewer="viser",
      device="cpu",
      num_steps=3,
      port=port,
    )
  )
  (server,) = servers
  assert server.get_host() == "127.0.0.1" and server.get_port() == port
  # The viewer drove the zero policy at every step, one [num_envs, A] batch each.
  assert len(actions) >= 3
  assert all(a.shape[0] == 1 and not a.any() for a in actions)


def _row_cells(table: str, start: str) -> list[str]:
  """The cells of the first line of ``table`` that contains ``start``."""
  row = next(line for line in table.splitlines() if start in line)
  return [c.strip() for c in row.strip("|").split("|")]


def test_bench_runs_at_its_smallest_size(tmp_path):
  from dribblelab.bench import bench

  out = tmp_path / "bench.md"
  text = bench(
    BenchConfig(
      env_counts=[2],
      steps=2,
      repeats=5,
      device="cpu",
      out=out,
      sims=["warp", "mujoco"],
      tasks=["Dribble-T1-Stage0"],
      train_envs=2,
      train_iterations=1,
      distill_envs=2,
      distill_iterations=1,
    )
  )
  assert out.read_text().strip() == text.strip()
  # The machine's speed, measured at the start and the end, bf16 only where the
  # CPU multiplies it in hardware.
  speeds = re.findall(r"(start|end): fp32 (\d+)(, bf16 (\d+))? GFLOP/s", text)
  assert [s[0] for s in speeds] == ["start", "end"]
  for _, fp32, with_bf16, bf16 in speeds:
    assert int(fp32) > 0
    assert bool(with_bf16) == bf16_matmul_in_hardware()
    assert not with_bf16 or int(bf16) > 0
  row = next(line for line in text.splitlines() if "| Dribble-T1-Stage0 | 2 |" in line)
  cells = [c.strip() for c in row.strip("|").split("|")]
  warp, c = float(cells[2]), float(cells[3])
  assert warp > 0 and c > 0
  # The rates are printed rounded to whole steps/s and the ratio, from the exact
  # ones, to 0.1: at this size (a few steps/s) rounding alone moves c / warp a lot.
  low, high = (c - 0.5) / (warp + 0.5), (c + 0.5) / max(warp - 0.5, 1e-9)
  assert low - 0.05 <= float(cells[4].rstrip("x")) <= high + 0.05
  assert "physics" in cells[5] and "managers" in cells[5]
  assert "| mujoco | 2 |" in text and "| warp | 2 |" in text
  # Stage-0 PPO on each backend with the update at each precision, all measured.
  phase1 = text.split("Training throughput, stage-0 PPO")[1].split("phase 2")[0]
  for sim in ("mujoco", "warp"):
    for precision in ("fp32", "bf16"):
      cells = _row_cells(phase1, f"| {sim} | 2 | {precision} |")
      assert all(float(c) > 0 for c in cells[3:6])
  first = next(line for line in phase1.splitlines() if "| 2 | fp32" in line)
  assert first.rstrip().endswith("| 1.00x |")
  assert "onnxruntime" in text and "pytorch" in text
  # Phase 2's rate on each backend at each CNN precision (the first row the
  # ratios' base), and the CNN in both layouts and both precisions, all measured.
  phase2 = text.split("Training throughput, phase 2")[1].split("visual module's CNN")[0]
  for sim in ("mujoco", "warp"):
    for precision in ("fp32, the batch in one call, elu", "bf16, 64 frames/call, elu"):
      cells = _row_cells(phase2, f"| {sim} | 2 | {precision} | 1 |")
      # The cpu preset's 8 env groups, capped at the 2 envs: one step per env.
      assert cells[4] == "2"
      samples, rollout, update, acting, rendering = map(float, cells[5:10])
      assert samples > 0 and update > 0
      # Acting and rendering are parts of the rollout, both measured.
      assert 0 < acting < rollout and 0 < rendering < rollout
      assert acting + rendering <= rollout + 0.01
      assert float(cells[10].rstrip("x")) > 0
  first = next(line for line in phase2.splitlines() if "| 2 | fp32" in line)
  assert first.rstrip().endswith("| 1.00x |")
  for layout in (
    "contiguous, fp32",
    "channels-last, fp32",
    "channels-last, bf16",
    "channels-last, bf16, 64 frames/call",
  ):
    row = next(line for line in text.splitlines() if f"| {layout} |" in line)
    assert all(float(c) > 0 for c in row.strip("|").split("|")[1:])


def test_bench_times_phase_2_at_each_depth_stride_and_cnn_activation(tmp_path):
  from dribblelab.bench import bench

  strided = dict(distill_envs=2, distill_iterations=1, distill_precisions=("bf16",))
  with pytest.raises(DribbleError, match="--depth-stride 2 is MuJoCo C's"):
    bench(
      BenchConfig(device="cpu", sims=["warp"], distill_depth_strides=(2,), **strided)
    )
  text = bench(
    BenchConfig(
      env_counts=[2],
      steps=1,
      repeats=2,
      device="cpu",
      sims=["mujoco"],
      tasks=["Dribble-T1-Stage0"],
      distill_depth_strides=(1, 2),
      distill_activations=("elu", "relu"),
      **strided,
    )
  )
  assert "--distill-depth-strides 1 2 --distill-activations elu relu" in text
  phase2 = text.split("Training throughput, phase 2")[1].split("visual module's CNN")[0]
  for stride in (1, 2):
    for activation in ("elu", "relu"):
      cnn = f"bf16, 64 frames/call, {activation}"
      cells = _row_cells(phase2, f"| mujoco | 2 | {cnn} | {stride} |")
      rollout, rendering, update = float(cells[6]), float(cells[9]), float(cells[7])
      assert 0 < rendering < rollout and update > 0
