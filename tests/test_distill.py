"""Phase 2: the visual module, its training, the deployable policy."""

from __future__ import annotations

import copy
import dataclasses
import inspect
import json
import math
import re
import shutil

import pytest
import torch
from test_phase1 import make_models

from dribblelab.checkpoints import DribbleError, load_checkpoint
from dribblelab.configs import DistillConfig
from dribblelab.policy.deployable import DeployablePolicy
from dribblelab.policy.visual import (
  FAST_FRAMES_PER_CALL,
  HIDDEN_DIM,
  LATENT_DIM,
  DepthCNN,
  VisualAdaptationModule,
  cnn_cost,
  resolve_cnn_compute,
  with_ego_motion,
)
from dribblelab.train.distill import (
  DistillTrainer,
  distill,
  resolve_budget,
  teacher_mix_at,
)
from dribblelab.train.distill_algorithm import LatentDistillation

H, W = 108, 192


def test_cpu_preset_holds_the_teacher_then_anneals_it():
  budget = resolve_budget(DistillConfig(preset="cpu"), "cpu")
  assert (budget.num_envs, budget.num_steps_per_env, budget.seq_len) == (256, 32, 32)
  assert budget.num_mini_batches == 8
  assert (
    resolve_budget(DistillConfig(preset="cpu", num_envs=4), "cpu").num_mini_batches == 4
  )
  # The teacher drives every episode for 60 iterations, then its share falls
  # linearly to 0 over the next 100.
  assert teacher_mix_at(budget, 0) == 1.0 == teacher_mix_at(budget, 59)
  assert teacher_mix_at(budget, 60) == 1.0
  assert teacher_mix_at(budget, 110) == pytest.approx(0.5)
  assert teacher_mix_at(budget, 160) == 0.0 == teacher_mix_at(budget, 300)
  # Explicit options win over the preset's; a span of 0 ends the teacher's
  # episodes right after the hold.
  own = resolve_budget(
    DistillConfig(
      preset="cpu", teacher_mix=0.4, teacher_hold_iterations=0, teacher_mix_iterations=0
    ),
    "cpu",
  )
  assert teacher_mix_at(own, 0) == 0.0
  paper = resolve_budget(DistillConfig(preset="paper"), "cpu")
  assert teacher_mix_at(paper, 0) == 0.5 and teacher_mix_at(paper, 100) == 0.25


@pytest.mark.parametrize(
  ("option", "value"),
  [("teacher_mix", 1.5), ("teacher_mix", -0.1), ("teacher_hold_iterations", -1)],
)
def test_teacher_schedule_options_out_of_range_are_refused(option: str, value: float):
  flag = "--" + option.replace("_", "-")
  with pytest.raises(DribbleError, match=flag):
    resolve_budget(DistillConfig(preset="cpu", **{option: value}), "cpu")


def test_shapes_are_the_papers():
  visual = VisualAdaptationModule()
  depth = torch.rand(3, 1, H, W)
  assert visual.cnn(depth).shape == (3, 64)
  out = visual.step(depth, torch.zeros(3, 2), visual.initial_hidden(3))
  assert out.hidden.shape == (3, HIDDEN_DIM) == (3, 256)
  assert out.z.shape == (3, LATENT_DIM) == (3, 64)
  assert {k: tuple(v.shape) for k, v in out.aux.items()} == {
    "ball_pos": (3, 3),
    "ball_vel": (3, 3),
    "obstacle_pos": (3, 2),
    "obstacle_vel": (3, 2),
  }
  assert out.obstacle_present.shape == out.ball_visible.shape == (3, 1)


def test_head_angles_change_the_estimate():
  torch.manual_seed(0)
  visual = VisualAdaptationModule()
  depth, hidden = torch.rand(1, 1, H, W), torch.zeros(1, HIDDEN_DIM)
  with torch.no_grad():
    ahead = visual.step(depth, torch.zeros(1, 2), hidden)
    turned = visual.step(depth, torch.tensor([[0.8, 0.3]]), hidden)
  assert not torch.allclose(ahead.aux["ball_pos"], turned.aux["ball_pos"])


def test_distill_refuses_a_head_offset_that_puts_the_ball_out_of_the_image(tmp_path):
  from dribblelab.train.distill import distill

  with pytest.raises(DribbleError, match="--head-aim-offset-deg 30.0: the ball would"):
    distill(DistillConfig(run_dir=tmp_path, head_aim_offset_deg=30.0))


def test_distill_refuses_a_depth_stride_off_the_image_or_off_mujoco_c(tmp_path):
  from dribblelab.train.distill import distill

  with pytest.raises(DribbleError, match="--depth-stride 5: choose one of 1, 2, 3, 4"):
    distill(DistillConfig(run_dir=tmp_path, sim="mujoco", depth_stride=5))
  with pytest.raises(DribbleError, match="--depth-stride 2 is MuJoCo C's"):
    distill(DistillConfig(run_dir=tmp_path, sim="warp", depth_stride=2))
  assert not any(tmp_path.iterdir())  # nothing written


def test_cnn_docstring_states_its_measured_cost():
  flops, params = cnn_cost(DepthCNN())
  doc = DepthCNN.__doc__ or ""
  assert f"{flops / 1e6:.2f} MFLOPs" in doc
  assert f"{params:,} parameters" in doc
  stated = int(
    re.search(r"\(([\d,]+)\) in the linear layer", doc).group(1).replace(",", "")
  )
  assert stated == DepthCNN().head[1].weight.numel() + DepthCNN().head[1].bias.numel()


def test_gru_state_resets_where_episodes_start():
  torch.manual_seed(0)
  visual = VisualAdaptationModule()
  depth = torch.rand(4, 2, 1, H, W)
  head = torch.randn(4, 2, 2)
  hidden = torch.randn(2, HIDDEN_DIM)
  starts = torch.zeros(4, 2, dtype=torch.bool)
  starts[2, 0] = True  # env 0 begins a new episode at frame 2
  with torch.no_grad():
    out = visual.sequence(depth, head, hidden, starts)
    fresh = visual.sequence(
      depth[2:, :1],
      head[2:, :1],
      torch.zeros(1, HIDDEN_DIM),
      torch.zeros(2, 1, dtype=torch.bool),
    )
    carried = visual.sequence(
      depth[:, 1:], head[:, 1:], hidden[1:], torch.zeros(4, 1, dtype=torch.bool)
    )
  torch.testing.assert_close(out.z[2:, 0], fresh.z[:, 0])
  torch.testing.assert_close(out.z[:, 1], carried.z[:, 0])
  assert not torch.allclose(out.z[3, 0], carried.z[3, 0])


def test_latent_loss_falls_when_overfitting_a_fixed_batch():
  torch.manual_seed(0)
  visual = VisualAdaptationModule()
  depth = torch.rand(4, 4, 1, H, W)
  head = torch.zeros(4, 4, 2)
  target = torch.randn(4, 4, LATENT_DIM)
  starts = torch.zeros(4, 4, dtype=torch.bool)
  optimizer = torch.optim.Adam(visual.parameters(), lr=1e-3)
  losses = []
  for _ in range(150):
    out = visual.sequence(depth, head, visual.initial_hidden(4), starts)
    loss = ((out.z - target) ** 2).sum(-1).mean()
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    losses.append(loss.item())
  assert losses[-1] < 0.1 * losses[0], (losses[0], losses[-1])


def test_bf16_cnn_follows_fp32_and_chunks_change_nothing():
  """The fast path's CNN (bf16 autocast, calls of 64 frames) gives the fp32
  path's embeddings and gradients to bf16's precision, in fp32, and leaves the
  weights alone; calls of 64 frames at fp32 give the one-call embedding."""
  torch.manual_seed(0)
  cnn = DepthCNN()
  weights = {k: v.clone() for k, v in cnn.state_dict().items()}
  depth = torch.rand(150, 1, H, W)  # not a multiple of 64: a short last call
  reference = cnn(depth)
  cnn.set_compute("fp32", FAST_FRAMES_PER_CALL)
  assert torch.allclose(cnn(depth), reference, atol=1e-5)

  def gradient(precision: str, frames_per_call: int | None) -> torch.Tensor:
    cnn.set_compute(precision, frames_per_call)
    cnn.zero_grad()
    out = cnn(depth)
    assert out.dtype == torch.float32
    out.pow(2).sum().backward()
    return torch.cat([p.grad.flatten() for p in cnn.parameters()])

  cnn.set_compute("bf16", FAST_FRAMES_PER_CALL)
  fast = cnn(depth)
  assert fast.dtype == torch.float32
  error = (fast - reference).norm() / reference.norm()
  assert 0.0 < error < 0.02, error  # bf16 indeed ran, and its error is bf16's
  g32, g16 = gradient("fp32", None), gradient("bf16", FAST_FRAMES_PER_CALL)
  assert torch.nn.functional.cosine_similarity(g32, g16, dim=0) > 0.995
  assert all(torch.equal(v, weights[k]) for k, v in cnn.state_dict().items())
  assert set(cnn.state_dict()) == set(weights)  # nothing of the mode is saved


def _out_of_place(cnn: DepthCNN) -> DepthCNN:
  """A copy of ``cnn`` whose activations write new tensors (torch's default)."""
  copy_ = copy.deepcopy(cnn)
  for layers in (copy_.conv, copy_.head):
    for index, layer in enumerate(layers):
      if isinstance(layer, (torch.nn.ELU, torch.nn.ReLU)):
        assert layer.inplace
        layers[index] = type(layer)()
  return copy_


@pytest.mark.parametrize("activation", ["elu", "relu"])
@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_in_place_activations_give_the_out_of_place_embeddings_and_gradients(
  precision, activation
):
  torch.manual_seed(0)
  cnn = DepthCNN(activation).set_compute(precision, FAST_FRAMES_PER_CALL)
  reference = _out_of_place(cnn)
  depth = torch.rand(80, 1, H, W)

  def outputs(model: DepthCNN) -> tuple[torch.Tensor, torch.Tensor]:
    model.zero_grad()
    out = model(depth)
    out.pow(2).sum().backward()
    return out.detach(), torch.cat([p.grad.flatten() for p in model.parameters()])

  (out, grad), (out_ref, grad_ref) = outputs(cnn), outputs(reference)
  # The forward pass computes the same values; the activation's backward reads its
  # output in place of its input, so gradients agree to the precision's rounding.
  assert torch.equal(out, out_ref)
  tolerance = 1e-5 if precision == "fp32" else 2e-2
  assert (grad - grad_ref).norm() / grad_ref.norm() < tolerance


def _phase2_data(visual: VisualAdaptationModule, config: dict) -> dict:
  """A phase-2 checkpoint's contents as load_visual reads them."""
  return {
    "visual_state_dict": visual.state_dict(),
    "infos": {"dribblelab": {"phase": 2, "config": config}},
  }


def test_a_module_is_rebuilt_with_the_cnn_activation_its_checkpoint_names(tmp_path):
  from dribblelab.policy.build import load_visual

  torch.manual_seed(0)
  relu = VisualAdaptationModule("relu").eval()
  assert not any(isinstance(m, torch.nn.ELU) for m in relu.cnn.modules())
  assert sum(isinstance(m, torch.nn.ReLU) for m in relu.cnn.modules()) == 5
  depth, head = torch.rand(3, 1, H, W), torch.zeros(3, 2)
  hidden = relu.initial_hidden(3)
  with torch.no_grad():
    expected = relu.step(depth, head, hidden).z
    path = tmp_path / "final.pt"
    loaded = load_visual(_phase2_data(relu, {"cnn_activation": "relu"}), path, "cpu")
    assert torch.equal(loaded.eval().step(depth, head, hidden).z, expected)
    # The weights alone load into either activation, which gives other outputs:
    # a checkpoint from before the setting reads as the ELU it was trained with.
    old = load_visual(_phase2_data(relu, {"seed": 42}), path, "cpu").eval()
    assert old.cnn.activation == "elu"
    assert not torch.allclose(old.step(depth, head, hidden).z, expected)
  with pytest.raises(DribbleError, match="CNN activation 'gelu'"):
    load_visual(_phase2_data(relu, {"cnn_activation": "gelu"}), path, "cpu")
  with pytest.raises(ValueError, match="unknown CNN activation 'gelu'"):
    DepthCNN("gelu")  # type: ignore[arg-type]


def test_a_module_with_ego_motion_reads_the_robots_motion_but_not_the_command():
  from dribblelab.spec import BALL_COMMAND, EGO_MOTION

  torch.manual_seed(0)
  ego = VisualAdaptationModule(ego_motion=True).eval()
  plain = VisualAdaptationModule().eval()
  assert ego.gru.input_size == plain.gru.input_size + EGO_MOTION.stop
  depth, head = torch.rand(4, 1, H, W), torch.rand(4, 2) - 0.5
  hidden = ego.initial_hidden(4)
  proprio = torch.randn(4, 73)
  moved, commanded = proprio.clone(), proprio.clone()
  moved[:, 2] += 1.0  # the gyro's yaw rate
  commanded[:, BALL_COMMAND] += 1.0  # the command reads the true ball: never read
  with torch.no_grad():
    z = ego.step(depth, head, hidden, proprio).z
    assert not torch.allclose(ego.step(depth, head, hidden, moved).z, z)
    assert torch.equal(ego.step(depth, head, hidden, commanded).z, z)
    # The paper's module reads no proprioception at all.
    assert torch.equal(
      plain.step(depth, head, hidden, proprio).z, plain.step(depth, head, hidden).z
    )
    # A window through the GRU gives what frame-by-frame steps give.
    frames, heads = torch.rand(3, 4, 1, H, W), torch.rand(3, 4, 2) - 0.5
    proprios = torch.randn(3, 4, 73)
    starts = torch.zeros(3, 4, dtype=torch.bool)
    window = ego.sequence(frames, heads, hidden, starts, proprios)
    state = hidden
    for t in range(3):
      out = ego.step(frames[t], heads[t], state, proprios[t])
      state = out.hidden
      torch.testing.assert_close(window.z[t], out.z, atol=1e-5, rtol=1e-5)
  with pytest.raises(ValueError, match="pass the actor's proprioception"):
    ego.step(depth, head, hidden)
  assert "ego_normalizer._mean" in ego.state_dict()
  assert not any(key.startswith("ego_normalizer") for key in plain.state_dict())


def test_the_ego_motion_statistics_are_learned_in_training_only():
  from dribblelab.spec import EGO_MOTION

  module = VisualAdaptationModule(ego_motion=True)
  proprio = 3.0 + 2.0 * torch.randn(512, 73)
  module.eval().learn_ego_motion_statistics(proprio)
  assert int(module.ego_normalizer.count) == 0
  module.train().learn_ego_motion_statistics(proprio)
  assert int(module.ego_normalizer.count) == 512
  expected = proprio[:, EGO_MOTION].mean(0)
  torch.testing.assert_close(module.ego_normalizer.mean, expected)
  VisualAdaptationModule().learn_ego_motion_statistics(proprio)  # nothing to learn


def test_a_trained_module_gains_ego_motion_computing_what_it_did():
  """with_ego_motion: the same outputs on any motion until training moves the new
  weights, every other weight as it was, and a gradient on the new inputs."""
  torch.manual_seed(0)
  plain = VisualAdaptationModule("relu")
  widened = with_ego_motion(plain)
  assert widened.ego_motion and widened.cnn.activation == "relu"
  depth, head = torch.rand(4, 1, H, W), torch.rand(4, 2) - 0.5
  hidden, proprio = plain.initial_hidden(4), 5.0 * torch.randn(4, 73)
  with torch.no_grad():
    before = plain.eval().step(depth, head, hidden)
    after = widened.eval().step(depth, head, hidden, proprio)
  torch.testing.assert_close(after.z, before.z, atol=1e-5, rtol=0)
  torch.testing.assert_close(after.hidden, before.hidden, atol=1e-5, rtol=0)
  old, new = plain.state_dict(), widened.state_dict()
  for key, value in old.items():
    if key != "gru.weight_ih":
      assert torch.equal(new[key], value), key
  columns = old["gru.weight_ih"].shape[1]
  assert torch.equal(new["gru.weight_ih"][:, :columns], old["gru.weight_ih"])
  assert not new["gru.weight_ih"][:, columns:].any()
  widened.train().step(depth, head, hidden, proprio).z.square().sum().backward()
  assert widened.gru.weight_ih.grad[:, columns:].abs().sum() > 0
  with pytest.raises(ValueError, match="already reads"):
    with_ego_motion(widened)


def test_a_module_is_rebuilt_with_ego_motion_where_its_checkpoint_says(tmp_path):
  from dribblelab.policy.build import load_visual

  torch.manual_seed(0)
  ego = VisualAdaptationModule(ego_motion=True).train()
  ego.learn_ego_motion_statistics(torch.randn(64, 73) * 5.0)
  ego.eval()
  path = tmp_path / "final.pt"
  loaded = load_visual(_phase2_data(ego, {"module_ego_motion": True}), path, "cpu")
  assert loaded.eval().ego_motion
  depth, head, proprio = torch.rand(2, 1, H, W), torch.zeros(2, 2), torch.randn(2, 73)
  hidden = ego.initial_hidden(2)
  with torch.no_grad():
    got = loaded.step(depth, head, hidden, proprio).z
    torch.testing.assert_close(got, ego.step(depth, head, hidden, proprio).z)
  # Read as the paper's module (a config without the setting), the weights do not fit.
  with pytest.raises(DribbleError, match="another architecture"):
    load_visual(_phase2_data(ego, {}), path, "cpu")


def test_phase_2_builds_the_module_as_the_checkpoint_it_continues(tmp_path):
  from dribblelab.train.distill import _module_build, _module_seed

  path = tmp_path / "model_10.pt"
  relu = _phase2_data(
    VisualAdaptationModule("relu", ego_motion=True),
    {"cnn_activation": "relu", "module_ego_motion": True},
  )
  elu = _phase2_data(VisualAdaptationModule(), {})
  # One seed, in the order phase 2 loads it: its own run, then --init-visual.
  init = DistillConfig(init_visual=path)
  seed = _module_seed(init, (None, None), relu, None)
  assert seed is not None and (seed.option, seed.continues) == ("--init-visual", True)
  resumed = _module_seed(init, (tmp_path / "model_20.pt", elu), relu, None)
  assert resumed is not None and resumed.option == "--resume"
  warm = _module_seed(DistillConfig(warm_start_visual=path), (None, None), None, relu)
  assert warm is not None and (warm.option, warm.continues) == (
    "--warm-start-visual",
    False,
  )
  assert _module_seed(DistillConfig(), (None, None), None, None) is None

  assert _module_build(DistillConfig(), None) == ("elu", False)
  fresh = DistillConfig(cnn_activation="relu", module_ego_motion=True)
  assert _module_build(fresh, None) == ("relu", True)
  assert _module_build(DistillConfig(), seed) == ("relu", True)
  assert _module_build(fresh, seed) == ("relu", True)
  assert _module_build(DistillConfig(), resumed) == ("elu", False)
  with pytest.raises(DribbleError, match="--init-visual .* --cnn-activation relu"):
    _module_build(DistillConfig(cnn_activation="elu"), seed)
  with pytest.raises(DribbleError, match="trained with --module-ego-motion True"):
    _module_build(DistillConfig(module_ego_motion=False), seed)
  with pytest.raises(DribbleError, match="--resume .* --cnn-activation elu"):
    _module_build(fresh, resumed)
  # A module without ego motion gains it where asked, except on --resume.
  widen = DistillConfig(init_visual=path, module_ego_motion=True)
  plain_seed = _module_seed(widen, (None, None), elu, None)
  assert _module_build(widen, plain_seed) == ("elu", True)
  warm_plain = _module_seed(
    DistillConfig(warm_start_visual=path), (None, None), None, elu
  )
  assert _module_build(DistillConfig(module_ego_motion=True), warm_plain) == (
    "elu",
    True,
  )
  with pytest.raises(DribbleError, match="--resume .* --module-ego-motion False"):
    _module_build(DistillConfig(module_ego_motion=True), resumed)
  with pytest.raises(DribbleError, match="--cnn-activation elu, not relu"):
    _module_build(
      DistillConfig(module_ego_motion=True, cnn_activation="relu"), plain_seed
    )


def test_cnn_precision_names_resolve_per_device(monkeypatch):
  import dribblelab.policy.visual as visual_module

  assert resolve_cnn_compute("fp32", "cpu") == ("fp32", None)
  assert resolve_cnn_compute("bf16", "cpu") == ("bf16", FAST_FRAMES_PER_CALL)
  assert resolve_cnn_compute("bf16", "cuda:0") == ("bf16", None)
  assert resolve_cnn_compute("auto", "cuda:0") == ("fp32", None)
  monkeypatch.setattr(visual_module, "bf16_matmul_in_hardware", lambda: True)
  assert resolve_cnn_compute("auto", "cpu") == ("bf16", FAST_FRAMES_PER_CALL)
  monkeypatch.setattr(visual_module, "bf16_matmul_in_hardware", lambda: False)
  assert resolve_cnn_compute("auto", "cpu") == ("fp32", None)
  with pytest.raises(ValueError, match="fp16"):
    resolve_cnn_compute("fp16", "cpu")  # type: ignore[arg-type]
  with pytest.raises(ValueError, match="fp16"):
    DepthCNN().set_compute("fp16")  # type: ignore[arg-type]


class FakeHead:
  """The head term's side the trainer talks to: it records each estimate."""

  def __init__(self):
    self.estimates = []
    self.aim_pitch_offset = None

  def set_ball_estimate(self, ball_pos_b, visible):
    self.estimates.append((ball_pos_b.clone(), visible.clone()))

  def set_aim_pitch_offset(self, radians):
    self.aim_pitch_offset = radians


class FakeActions:
  def __init__(self):
    self.head = FakeHead()

  def get_term(self, name):
    assert name == "head"
    return self.head


class FakeTerminations:
  """Env 1 falls at every step; nothing else fires."""

  def get_term(self, name):
    return torch.tensor([False, name == "fall"])


class FakeDepthEnv:
  """Just what the phase-2 trainer reads from an env, with random frames. Env 0's
  episode never ends; env 1's ends every step, in a fall."""

  num_envs = 2
  device = "cpu"

  def __init__(self, obs):
    self.obs = obs
    self.generator = torch.Generator().manual_seed(0)
    self.action_manager = FakeActions()
    self.termination_manager = FakeTerminations()
    self.episode_length_buf = torch.zeros(2, dtype=torch.long)

  def _obs(self):
    g = self.generator
    privileged = torch.randn(2, 11, generator=g)
    privileged[:, 10] = (privileged[:, 10] > 0).float()
    return {
      "actor": torch.randn(2, self.obs["actor"].shape[-1], generator=g),
      "privileged": privileged,
      "critic": torch.randn(2, 5, generator=g),
      "depth": torch.rand(2, 1, H, W, generator=g),
      "head": torch.randn(2, 2, generator=g),
      "ball_visible": (torch.rand(2, 1, generator=g) > 0.5).float(),
    }

  def step(self, action):
    assert action.shape == (2, 4)
    done = torch.tensor([False, True])
    self.episode_length_buf += 1
    self.episode_length_buf[done] = 0
    return self._obs(), torch.zeros(2), done, torch.zeros(2, dtype=torch.bool), {}


def _trainer(env, actor, visual, steps=4, seq_len=2):
  for p in actor.parameters():
    p.requires_grad_(False)
  optimizer = torch.optim.Adam(visual.parameters(), 1e-3)
  return DistillTrainer(
    DistillConfig(), env, actor.eval(), visual, optimizer, steps, seq_len
  )


def test_the_trainer_aims_the_head_by_its_configured_offset():
  obs, actor, _ = make_models()
  env = FakeDepthEnv(obs)
  optimizer = torch.optim.Adam(VisualAdaptationModule().parameters(), 1e-3)
  DistillTrainer(
    DistillConfig(head_aim_offset_deg=12.0),
    env,
    actor.eval(),
    VisualAdaptationModule(),
    optimizer,
    4,
    2,
  )
  assert env.action_manager.get_term("head").aim_pitch_offset == pytest.approx(
    math.radians(12.0)
  )


def test_phase2_update_leaves_the_policy_bit_identical():
  from tensordict import TensorDict

  obs, actor, _ = make_models()
  actor = actor.eval()
  for p in actor.parameters():
    p.requires_grad_(False)
  env = FakeDepthEnv(obs)
  visual = VisualAdaptationModule()
  before_actor = copy.deepcopy(actor.state_dict())
  before_visual = copy.deepcopy(visual.state_dict())
  trainer = DistillTrainer(
    DistillConfig(),
    env,
    actor,
    visual,
    torch.optim.Adam(visual.parameters(), 1e-3),
    4,
    2,
  )
  first = TensorDict(env._obs(), batch_size=[2])
  logs, _ = trainer.iteration(first, mix=0.5)
  assert logs["latent"] > 0 and "ball_pos" in logs and "obs_vel" in logs
  assert logs["ball_visible"] > 0 and logs["obs_present"] > 0
  for key, value in actor.state_dict().items():
    assert torch.equal(value, before_actor[key]), key
  assert any(
    not torch.equal(v, before_visual[k]) for k, v in visual.state_dict().items()
  )


def _rollout_frames(env: FakeDepthEnv, length: int) -> dict[str, torch.Tensor]:
  """``length`` frames of ``env``'s envs, laid out as the trainer's rollout
  hands them to the update ([T, B, ...]), no episode starting among them."""
  steps = [env._obs() for _ in range(length)]
  return {
    "depth": torch.stack([o["depth"] for o in steps]),
    "head": torch.stack([o["head"] for o in steps]),
    "privileged": torch.stack([o["privileged"] for o in steps]),
    "visible": torch.stack([o["ball_visible"] for o in steps]),
    "starts": torch.zeros(length, env.num_envs, dtype=torch.bool),
  }


def test_the_update_rule_learns_from_frames_alone():
  """The algorithm needs no env: a rollout's frames and window states suffice,
  and it moves the visual module only."""
  obs, actor, _ = make_models()
  for p in actor.parameters():
    p.requires_grad_(False)
  env = FakeDepthEnv(obs)
  visual = VisualAdaptationModule()
  alg = LatentDistillation(
    DistillConfig(), actor.eval(), visual, torch.optim.Adam(visual.parameters()), 2
  )
  frames = _rollout_frames(env, 4)
  before_actor = copy.deepcopy(actor.state_dict())
  before_visual = copy.deepcopy(visual.state_dict())
  hidden = [visual.initial_hidden(2), visual.initial_hidden(2)]
  logs = alg.update(frames, hidden)
  assert logs["total"] > logs["latent"] > 0 and logs["ball_pos_error_m"] > 0
  # The yardstick: the target latent's variance over each window, summed over dims.
  with torch.no_grad():
    targets = [actor.encode(frames["privileged"][w : w + 2]) for w in (0, 2)]
  spread = [z.reshape(-1, z.shape[-1]).var(dim=0).sum().item() for z in targets]
  assert logs["latent_spread"] == pytest.approx(sum(spread) / 2, rel=1e-4)
  assert all(torch.equal(v, before_actor[k]) for k, v in actor.state_dict().items())
  assert any(
    not torch.equal(v, before_visual[k]) for k, v in visual.state_dict().items()
  )


def test_env_groups_give_one_step_each_and_every_env_its_own_state(monkeypatch):
  """Two windows x two groups of one env: four optimizer steps, each on one env's
  frames, run from that env's own GRU state."""
  obs, actor, _ = make_models()
  actor.requires_grad_(False)
  env = FakeDepthEnv(obs)
  visual = VisualAdaptationModule()
  optimizer = torch.optim.Adam(visual.parameters())
  alg = LatentDistillation(DistillConfig(), actor.eval(), visual, optimizer, 2, 2)
  frames = _rollout_frames(env, 4)
  # Env 1's window states are told apart from env 0's by their value.
  hidden = [torch.stack([torch.zeros(256), torch.ones(256)]) for _ in range(2)]
  seen: list[tuple[int, float]] = []
  sequence = visual.sequence

  def spy(depth, head, start_hidden, starts, proprio=None):
    seen.append((depth.shape[1], float(start_hidden.mean())))
    return sequence(depth, head, start_hidden, starts, proprio)

  monkeypatch.setattr(visual, "sequence", spy)
  optimizer_steps = []
  original_step = optimizer.step
  monkeypatch.setattr(
    optimizer, "step", lambda: optimizer_steps.append(original_step())
  )
  alg.update(frames, hidden)
  assert len(optimizer_steps) == 4
  assert [batch for batch, _ in seen] == [1, 1, 1, 1]
  assert sorted(state for _, state in seen) == [0.0, 0.0, 1.0, 1.0]


def test_teacher_latent_is_drawn_once_per_episode(monkeypatch):
  from tensordict import TensorDict

  obs, actor, _ = make_models()
  env = FakeDepthEnv(obs)
  visual = VisualAdaptationModule()
  trainer = _trainer(env, actor, visual, steps=16, seq_len=16)
  z_priv, teacher, student_ball = [], [], []
  encode, action_mean, step = actor.encode, actor.action_mean, visual.step

  def spy_encode(privileged):
    z_priv.append(encode(privileged))
    return z_priv[-1]

  def spy_action_mean(proprio, z):
    teacher.append(torch.isclose(z, z_priv[-1]).all(dim=-1))  # [B]
    return action_mean(proprio, z)

  truth, in_view = [], []

  def spy_step(*args):
    out = step(*args)
    student_ball.append(out.aux["ball_pos"])
    return out

  def spy_env_step(action):
    stepped = env_step(action)
    truth.append(stepped[0]["privileged"][:, 0:3])
    in_view.append(stepped[0]["ball_visible"][:, 0] > 0.5)
    return stepped

  monkeypatch.setattr(actor, "encode", spy_encode)
  monkeypatch.setattr(actor, "action_mean", spy_action_mean)
  monkeypatch.setattr(visual, "step", spy_step)
  env_step = env.step
  monkeypatch.setattr(env, "step", spy_env_step)
  torch.manual_seed(0)
  first = env._obs()
  truth.append(first["privileged"][:, 0:3])
  in_view.append(first["ball_visible"][:, 0] > 0.5)
  trainer.rollout(TensorDict(first, batch_size=[2]), mix=0.5)
  sources = torch.stack(teacher)  # [T, B]
  # Env 0 plays one episode: one source throughout. Env 1 starts an episode at
  # every step, so it draws anew each time and meets both sources.
  assert sources[:, 0].all() or not sources[:, 0].any(), sources[:, 0]
  assert sources[:, 1].any() and not sources[:, 1].all(), sources[:, 1]
  # The head is aimed as evaluation aims it, teacher or not: at the student's
  # estimate where the ball is in view, at the true ball where it is not.
  aimed = env.action_manager.head.estimates
  assert len(aimed) == 16
  shown = torch.stack(in_view[:16])
  assert shown.any() and not shown.all(), shown
  for t, ((ball_pos, trusted), student) in enumerate(
    zip(aimed, student_ball, strict=True)
  ):
    expected = torch.where(shown[t].unsqueeze(-1), student, truth[t])
    torch.testing.assert_close(ball_pos, expected)
    assert trusted.all()


def test_phase2_counts_episode_ends_by_who_drove_them(monkeypatch):
  from tensordict import TensorDict

  obs, actor, _ = make_models()
  env = FakeDepthEnv(obs)
  trainer = _trainer(env, actor, VisualAdaptationModule(), steps=4, seq_len=2)
  seen_in_view = []
  env_step = env.step

  def spy_env_step(action):
    stepped = env_step(action)
    seen_in_view.append(stepped[0]["ball_visible"][:, 0])
    return stepped

  monkeypatch.setattr(env, "step", spy_env_step)
  first = env._obs()
  # The student drives every episode: env 1 falls at each of the 4 steps, after
  # one step each; env 0's episode goes on.
  logs, obs_next = trainer.iteration(TensorDict(first, batch_size=[2]), mix=0.0)
  assert logs["Episode_Ends/fall"] == 4 and logs["Student_Ends/fall"] == 4
  assert logs["Student_Ends/episodes"] == 4 and logs["Student_Ends/success"] == 0
  assert logs["student_episode_length_s"] == pytest.approx(0.02)
  frames_in_view = torch.stack([first["ball_visible"][:, 0], *seen_in_view[:3]])
  assert logs["student_ball_in_view"] == pytest.approx(frames_in_view.mean().item())
  # The teacher drives every new episode: env 1's falls count, not as the student's.
  logs, _ = trainer.iteration(obs_next, mix=1.0)
  assert logs["Episode_Ends/fall"] == 4 and logs["Student_Ends/episodes"] == 0
  assert "student_episode_length_s" not in logs


def test_the_student_acts_on_the_true_ball_out_of_view_in_ground_truth_mode():
  obs, actor, _ = make_models()
  visual = VisualAdaptationModule().eval()
  g = torch.Generator().manual_seed(3)
  privileged = torch.randn(2, 11, generator=g)
  privileged[:, 10] = 1.0
  frame = {
    "actor": obs["actor"][:2],
    "depth": torch.rand(2, 1, H, W, generator=g),
    "head": torch.zeros(2, 2),
    "ball_visible": torch.tensor([[1.0], [0.0]]),  # env 1's ball is out of view
  }
  moved = privileged.clone()
  moved[:, 0:3] += 0.5
  student = torch.zeros(2, 1, dtype=torch.bool)

  def act(mode: str, truth: torch.Tensor):
    alg = LatentDistillation(
      DistillConfig(out_of_view=mode), actor.eval(), visual, None, 2
    )
    action, _, (aim, trusted) = alg.act(
      {**frame, "privileged": truth}, visual.initial_hidden(2), student
    )
    return action, aim, trusted

  truth_action, truth_aim, trusted = act("ground-truth", privileged)
  moved_action, moved_aim, _ = act("ground-truth", moved)
  # In view (env 0) the student sees no truth; out of view (env 1) it acts on it.
  torch.testing.assert_close(moved_action[0], truth_action[0])
  assert not torch.allclose(moved_action[1], truth_action[1])
  torch.testing.assert_close(moved_aim[1], moved[1, 0:3])
  assert trusted.all()
  # Depth only: the true ball changes nothing.
  torch.testing.assert_close(act("none", moved)[0], act("none", privileged)[0])


def test_a_bending_actor_bends_around_the_truth_when_the_teacher_drives_only():
  """Phase 2 beside a ``bent`` actor: rows the teacher's latent drives bend the
  command around the true blocker; the student's rows bend around the student's
  own estimate, which here holds no obstacle, so they do not."""
  from tensordict import TensorDict

  from dribblelab.policy.actor import PrivilegedEncoderModel
  from dribblelab.spec import BALL_COMMAND
  from dribblelab.train.dagger import with_detour_command

  g = torch.Generator().manual_seed(4)
  privileged = torch.zeros(2, 11)
  privileged[:, 0:3] = torch.tensor([0.4, 0.0, 0.1])  # the ball ahead
  privileged[:, 6:8] = torch.tensor([1.2, 0.1])  # and a blocker beyond it
  privileged[:, 10] = 1.0
  proprio = torch.randn(2, 73, generator=g)
  proprio[:, BALL_COMMAND] = torch.tensor([0.6, 0.0])
  obs = TensorDict({"actor": proprio, "privileged": privileged}, batch_size=[2])
  groups = {"actor": ["actor", "privileged"]}
  torch.manual_seed(0)
  plain = PrivilegedEncoderModel(obs, groups, "actor", 4, hidden_dims=(32,)).eval()
  bending = copy.deepcopy(plain)
  bending.set_command_bend(0.9, 0.9)
  visual = VisualAdaptationModule().eval()
  with torch.no_grad():  # a module that sees no obstacle
    visual.presence_head.bias.fill_(-10.0)
  frame = {
    "actor": proprio,
    "privileged": privileged,
    "depth": torch.rand(2, 1, H, W, generator=g),
    "head": torch.zeros(2, 2),
    "ball_visible": torch.ones(2, 1),
  }

  def act(actor, frame, teacher: bool):
    alg = LatentDistillation(DistillConfig(out_of_view="none"), actor, visual, None, 2)
    use = torch.full((2, 1), teacher)
    action, out, _ = alg.act(frame, visual.initial_hidden(2), use)
    return action, out

  told = {**frame, "actor": with_detour_command(obs, 0.9, 0.9)["actor"]}
  assert not torch.equal(told["actor"], proprio)  # the truth bends the command
  torch.testing.assert_close(act(bending, frame, True)[0], act(plain, told, True)[0])
  student, out = act(bending, frame, False)
  assert (out.obstacle_present <= 0).all()  # the student's estimate: no obstacle
  torch.testing.assert_close(student, act(plain, frame, False)[0])
  assert not torch.allclose(student, act(plain, told, False)[0])


def test_ground_truth_mode_substitutes_the_ball_position_only():
  from dribblelab.eval.policies import DeployableEvalPolicy
  from dribblelab.policy.visual import privileged_estimate

  obs, actor, _ = make_models()
  torch.manual_seed(0)
  visual = VisualAdaptationModule().eval()
  head = FakeHead()
  policy = DeployableEvalPolicy(visual, actor, head, "ground-truth")
  g = torch.Generator().manual_seed(1)
  frame = {
    "actor": obs["actor"][:1],
    "depth": torch.rand(1, 1, H, W, generator=g),
    "head": torch.tensor([[0.3, 0.6]]),
  }
  truth = torch.randn(1, 11, generator=g)
  truth[:, 10] = 1.0

  def act(privileged: torch.Tensor, in_view: bool) -> torch.Tensor:
    policy.hidden = None  # every call from the same fresh GRU state
    return policy.act({**frame, "privileged": privileged}, torch.tensor([in_view]))

  moved_obstacle = truth.clone()
  moved_obstacle[:, 6:10] += 1.0
  moved_ball = truth.clone()
  moved_ball[:, 0:3] += 0.5
  out_of_view = act(truth, False)
  # Out of view only the true ball position enters, encoded with the module's
  # other estimates by the phase-1 encoder.
  torch.testing.assert_close(act(moved_obstacle, False), out_of_view)
  assert not torch.allclose(act(moved_ball, False), out_of_view)
  with torch.no_grad():
    out = visual.step(frame["depth"], frame["head"], visual.initial_hidden(1))
    substituted = privileged_estimate(out)
    substituted[:, 0:3] = moved_ball[:, 0:3]
    expected = actor.action_mean(frame["actor"], actor.encode(substituted))
  torch.testing.assert_close(act(moved_ball, False), expected)
  ball_pos, visible = head.estimates[-1]  # the head aims at the same position
  torch.testing.assert_close(ball_pos, moved_ball[:, 0:3])
  assert visible.all()
  # In view the policy sees no ground truth at all.
  torch.testing.assert_close(act(moved_ball, True), act(truth, True))


def test_deployable_forward_needs_only_proprio_head_depth_and_state():
  obs, actor, _ = make_models()
  policy = DeployablePolicy(VisualAdaptationModule(), actor)
  assert list(inspect.signature(policy.forward).parameters) == [
    "proprio",
    "head_joint_pos",
    "depth",
    "hidden",
  ]
  assert not any(name.startswith("encoder") for name, _ in policy.named_parameters())
  proprio = obs["actor"][:2]
  action, hidden, *aux = policy(
    proprio, torch.zeros(2, 2), torch.rand(2, 1, H, W), torch.zeros(2, HIDDEN_DIM)
  )
  assert action.shape == (2, 4) and hidden.shape == (2, HIDDEN_DIM)
  assert [a.shape[-1] for a in aux] == [3, 3, 2, 2, 1, 1]
  assert all(((p >= 0.0) & (p <= 1.0)).all() for p in aux[-2:])  # probabilities
  # Same action as the actor on the same latent.
  z = policy.visual.step(
    torch.rand(2, 1, H, W), torch.zeros(2, 2), torch.zeros(2, HIDDEN_DIM)
  ).z
  torch.testing.assert_close(
    policy.mlp(torch.cat([policy.obs_normalizer(proprio), z], -1)),
    actor.action_mean(proprio, z),
  )


@pytest.mark.slow
def test_distillation_rollout_meets_all_three_scene_kinds():
  from conftest import build_env
  from tensordict import TensorDict

  from dribblelab.policy.build import build_actor
  from dribblelab.tasks.dribble.stages import DEPTH_TASK_ID

  env = build_env(DEPTH_TASK_ID, num_envs=6, play=False, sim="mujoco")
  try:
    torch.manual_seed(0)
    obs, _ = env.reset()
    obs = TensorDict(obs, batch_size=[env.num_envs])
    actor = build_actor(obs, env.action_manager.total_action_dim)
    trainer = _trainer(env, actor, VisualAdaptationModule(), steps=3, seq_len=3)
    _, _, frames = trainer.rollout(obs, mix=0.0)
  finally:
    env.close()
  privileged = frames["privileged"]  # [T, B, 11]
  present = privileged[..., 10].bool().any(0)
  moving = privileged[..., 8:10].norm(dim=-1).gt(0.0).any(0)
  kinds = {"absent": ~present, "static": present & ~moving, "attacker": moving}
  assert all(k.any() for k in kinds.values()), {k: v.tolist() for k, v in kinds.items()}
  assert frames["head"].shape == (3, 6, 2) and frames["visible"].shape == (3, 6, 1)


@pytest.mark.slow
def test_distill_smoke_writes_a_deployable_checkpoint(distilled_run):
  data = load_checkpoint(distilled_run / "phase2" / "final.pt")
  assert "visual_state_dict" in data and data["infos"]["dribblelab"]["finished"]
  stage3 = load_checkpoint(distilled_run / "stage3" / "final.pt")
  for key, value in stage3["actor_state_dict"].items():
    assert torch.equal(data["actor_state_dict"][key], value)
  assert list((distilled_run / "phase2").glob("events.out.tfevents.*"))
  # The precision the CNN ran at is the resolved one, never "auto".
  config = json.loads((distilled_run / "phase2" / "distill_config.json").read_text())
  assert config["cnn_precision"] == resolve_cnn_compute("auto", "cpu")[0]
  assert config["cnn_activation"] == "elu"
  # The curves read phase 2's training time and losses from these logs.
  from dribblelab.report.curves import stage_curve

  rows = stage_curve(distilled_run / "phase2").rows
  assert rows and rows[-1]["hours"] > 0.0
  assert all(rows[-1][c] is not None for c in ("latent_loss", "obstacle_pos_loss_m2"))


@pytest.mark.slow
def test_distill_resume_continues_from_the_last_checkpoint(
  distilled_run, tmp_path, monkeypatch
):
  from dribblelab.train import distill as distill_module

  # A copy: the session's distilled run stays whole for the tests that read it.
  run = tmp_path / "run"
  shutil.copytree(distilled_run, run)
  phase2 = run / "phase2"
  (phase2 / "final.pt").unlink()
  (phase2 / "model_2.pt").unlink()
  seen = []
  original = distill_module.DistillTrainer.iteration

  lengths = []

  def spy(self, obs, mix):
    seen.append(mix)
    lengths.append(self.env.episode_length_buf.clone())
    return original(self, obs, mix)

  monkeypatch.setattr(distill_module.DistillTrainer, "iteration", spy)
  distill(DistillConfig(run_dir=run, preset="smoke", device="cpu", resume=True))
  assert len(seen) == 1  # only iteration 2 was left
  assert seen[0] == pytest.approx(0.5 * (1 - 2 / 200))
  # Before its first step each env stands at a random point of its episode, not
  # all at 0 as reset() leaves them.
  assert int(lengths[0].max()) > 0 and len(set(lengths[0].tolist())) > 1


def test_distill_bad_inputs(tmp_path):
  with pytest.raises(DribbleError, match="does not exist"):
    distill(DistillConfig(run_dir=tmp_path / "none", device="cpu"))
  with pytest.raises(DribbleError, match="must be positive"):
    distill(DistillConfig(run_dir=tmp_path, iterations=0, device="cpu"))
  assert not (tmp_path / "phase2").exists()


@pytest.mark.slow
def test_visual_module_of_another_architecture_is_refused(distilled_run, tmp_path):
  from dribblelab.policy.build import load_visual

  data = load_checkpoint(distilled_run / "phase2" / "final.pt")
  data["visual_state_dict"]["cnn.conv.0.weight"] = torch.zeros(8, 1, 5, 5)
  with pytest.raises(DribbleError, match="another architecture"):
    load_visual(data, tmp_path / "x.pt", "cpu")


@pytest.mark.slow
def test_distill_refuses_an_activation_other_than_its_init_visuals(
  distilled_run, tmp_path
):
  from dribblelab.checkpoints import atomic_save

  data = load_checkpoint(distilled_run / "phase2" / "final.pt")
  data["infos"]["dribblelab"]["config"]["cnn_activation"] = "relu"
  relu = tmp_path / "relu.pt"
  atomic_save(data, relu)
  out = tmp_path / "continued"
  with pytest.raises(DribbleError, match="--cnn-activation relu, not elu"):
    distill(
      DistillConfig(
        run_dir=distilled_run,
        init_visual=relu,
        out_dir=out,
        iterations=int(data["iter"]) + 2,
        preset="smoke",
        device="cpu",
        cnn_activation="elu",
      )
    )
  assert not out.exists()


@pytest.mark.slow
def test_phase_2_gives_a_trained_module_ego_motion(distilled_run, tmp_path, capsys):
  """--init-visual with a module without ego motion and --module-ego-motion True:
  the run continues that module's iterations, widened, and records the setting."""
  from dribblelab.policy.build import load_visual

  source = distilled_run / "phase2" / "final.pt"
  data = load_checkpoint(source)
  out = tmp_path / "widened"
  final = distill(
    DistillConfig(
      run_dir=distilled_run,
      init_visual=source,
      out_dir=out,
      iterations=int(data["iter"]) + 2,
      preset="smoke",
      device="cpu",
      module_ego_motion=True,
    )
  )
  assert "its GRU's weights on those inputs start at zero" in capsys.readouterr().out
  trained = load_checkpoint(final)
  assert int(trained["iter"]) == int(data["iter"]) + 1
  assert json.loads((out / "distill_config.json").read_text())["module_ego_motion"]
  visual = load_visual(trained, final, "cpu")
  assert visual.ego_motion and int(visual.ego_normalizer.count) > 0
  columns = data["visual_state_dict"]["gru.weight_ih"].shape[1]
  assert visual.gru.weight_ih[:, columns:].abs().sum() > 0  # trained from zero


@pytest.mark.slow
def test_phase_2_trains_and_exports_a_module_with_ego_motion(distilled_run, tmp_path):
  """End to end: phase 2 with --module-ego-motion records it, learns the input's
  statistics from its rollouts, and the exported graph feeds the module from its
  proprio input as PyTorch does."""
  import numpy as np
  import onnxruntime as ort

  from dribblelab.deploy.export import DEPLOYABLE_INPUTS, export_checkpoint
  from dribblelab.policy.build import load_visual

  out = tmp_path / "ego"
  final = distill(
    DistillConfig(
      checkpoint=distilled_run / "stage3" / "final.pt",
      out_dir=out,
      preset="smoke",
      device="cpu",
      iterations=1,
      module_ego_motion=True,
    )
  )
  data = load_checkpoint(final)
  assert json.loads((out / "distill_config.json").read_text())["module_ego_motion"]
  visual = load_visual(data, final, "cpu").eval()
  assert visual.ego_motion and int(visual.ego_normalizer.count) > 0
  onnx_path = export_checkpoint(final, tmp_path / "export")[0]
  session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
  generator = torch.Generator().manual_seed(3)
  proprio = torch.randn(1, 73, generator=generator)
  inputs = [proprio, torch.zeros(1, 2), torch.rand(1, 1, H, W), torch.zeros(1, 256)]
  turned = [proprio.clone(), *inputs[1:]]
  turned[0][0, 2] += 2.0  # a yaw rate: the module's estimate, and so its outputs, move

  def onnx(feed):
    names = dict(zip(DEPLOYABLE_INPUTS, (x.numpy() for x in feed), strict=True))
    return session.run(None, names)

  got, got_turned = onnx(inputs), onnx(turned)
  with torch.no_grad():
    out = visual.step(inputs[2], inputs[1], inputs[3], proprio)
  # The graph's outputs after the action: the GRU state, then the ball's and the
  # obstacle's estimates, as the module computes them in PyTorch.
  expected = [out.hidden, *(out.aux[k] for k in ("ball_pos", "ball_vel"))]
  for want, have in zip(expected, got[1:4], strict=True):
    np.testing.assert_allclose(have, want.numpy(), atol=1e-4, rtol=0)
  assert np.abs(got_turned[1] - got[1]).max() > 1e-3


def _lerp(old: dict, new: dict, decay: float) -> dict:
  return {k: decay * old[k] + (1 - decay) * new[k] for k in old}


def _close(a: dict, b: dict) -> bool:
  return all(torch.allclose(a[k], b[k], atol=1e-6) for k in a)


@pytest.mark.slow
def test_phase_2_checkpoints_the_average_and_resumes_from_the_raw_weights(
  distilled_run, tmp_path, monkeypatch
):
  """With --module-ema-decay every checkpoint's module is the running average of
  the raw weights after each iteration, the raw weights beside it; --resume
  trains on from the raw weights and goes on averaging."""
  from dribblelab.checkpoints import TRAINING_VISUAL_KEY
  from dribblelab.train import distill as distill_module

  out = tmp_path / "averaged"
  run = DistillConfig(
    checkpoint=distilled_run / "stage3" / "final.pt",
    out_dir=out,
    preset="smoke",
    device="cpu",
    iterations=3,
    save_interval=1,
    module_ema_decay=0.5,
  )
  distill(run)
  saved = [load_checkpoint(out / f"model_{it}.pt") for it in range(3)]
  raw = [data[TRAINING_VISUAL_KEY] for data in saved]
  average = [data["visual_state_dict"] for data in saved]
  assert _close(average[0], raw[0])  # the first iteration is copied
  assert not _close(raw[1], raw[0])
  for it in (1, 2):
    assert _close(average[it], _lerp(average[it - 1], raw[it], 0.5))
  final = load_checkpoint(out / "final.pt")
  assert final["infos"]["dribblelab"]["module_average"] == {
    "decay": 0.5,
    "iterations": 3,
  }
  assert _close(final["visual_state_dict"], average[2])

  (out / "final.pt").unlink()
  (out / "model_2.pt").unlink()
  started_from = []
  original = distill_module.DistillTrainer.iteration

  def spy(self, obs, mix):
    started_from.append(copy.deepcopy(self.alg.visual.state_dict()))
    return original(self, obs, mix)

  monkeypatch.setattr(distill_module.DistillTrainer, "iteration", spy)
  # A step size given on resume replaces the one Adam's saved state carries.
  distill(dataclasses.replace(run, resume=True, learning_rate=1e-4))
  assert len(started_from) == 1 and _close(started_from[0], raw[1])
  resumed = load_checkpoint(out / "model_2.pt")
  assert resumed["optimizer_state_dict"]["param_groups"][0]["lr"] == 1e-4
  assert saved[1]["optimizer_state_dict"]["param_groups"][0]["lr"] == 5e-4
  assert _close(
    resumed["visual_state_dict"],
    _lerp(average[1], resumed[TRAINING_VISUAL_KEY], 0.5),
  )
  assert resumed["infos"]["dribblelab"]["module_average"]["iterations"] == 3


def test_phase_2_steps_at_the_rate_asked_else_at_the_continued_runs(tmp_path):
  from dribblelab.train.distill import LEARNING_RATE, _learning_rate, _ModuleSeed

  saved = {"optimizer_state_dict": {"param_groups": [{"lr": 2e-4}]}}
  path = tmp_path / "model_9.pt"
  continued = _ModuleSeed("--init-visual", path, saved, continues=True)
  warm = _ModuleSeed("--warm-start-visual", path, saved, continues=False)
  shipped = _ModuleSeed("--init-visual", path, {}, continues=True)
  assert _learning_rate(DistillConfig(), None) == LEARNING_RATE == 5e-4
  assert _learning_rate(DistillConfig(), continued) == 2e-4
  assert _learning_rate(DistillConfig(learning_rate=1e-4), continued) == 1e-4
  assert _learning_rate(DistillConfig(), warm) == 5e-4  # a fresh run's own
  assert _learning_rate(DistillConfig(), shipped) == 5e-4  # no optimizer state
