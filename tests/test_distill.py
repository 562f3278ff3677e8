"""Phase 2: the visual module, its training, the deployable policy."""

from __future__ import annotations

import copy
import inspect
import re

import pytest
import torch
from test_phase1 import make_models

from dribblelab.policy.deployable import DeployablePolicy
from dribblelab.policy.visual import (
  HIDDEN_DIM,
  LATENT_DIM,
  DepthCNN,
  VisualAdaptationModule,
  cnn_cost,
)
from dribblelab.train.checkpoints import DribbleError, load_checkpoint
from dribblelab.train.distill import DistillConfig, _Trainer, distill

H, W = 108, 192


def test_shapes_are_the_papers():
  visual = VisualAdaptationModule()
  depth = torch.rand(3, 1, H, W)
  assert visual.cnn(depth).shape == (3, 64)
  out = visual.step(depth, visual.initial_hidden(3))
  assert out.hidden.shape == (3, HIDDEN_DIM) == (3, 256)
  assert out.z.shape == (3, LATENT_DIM) == (3, 64)
  assert {k: tuple(v.shape) for k, v in out.aux.items()} == {
    "ball_pos": (3, 3),
    "ball_vel": (3, 3),
    "obstacle_pos": (3, 2),
    "obstacle_vel": (3, 2),
  }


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
  hidden = torch.randn(2, HIDDEN_DIM)
  starts = torch.zeros(4, 2, dtype=torch.bool)
  starts[2, 0] = True  # env 0 begins a new episode at frame 2
  with torch.no_grad():
    out = visual.sequence(depth, hidden, starts)
    fresh = visual.sequence(
      depth[2:, :1], torch.zeros(1, HIDDEN_DIM), torch.zeros(2, 1, dtype=torch.bool)
    )
    carried = visual.sequence(
      depth[:, 1:], hidden[1:], torch.zeros(4, 1, dtype=torch.bool)
    )
  torch.testing.assert_close(out.z[2:, 0], fresh.z[:, 0])
  torch.testing.assert_close(out.z[:, 1], carried.z[:, 0])
  assert not torch.allclose(out.z[3, 0], carried.z[3, 0])


def test_latent_loss_falls_when_overfitting_a_fixed_batch():
  torch.manual_seed(0)
  visual = VisualAdaptationModule()
  depth = torch.rand(4, 4, 1, H, W)
  target = torch.randn(4, 4, LATENT_DIM)
  starts = torch.zeros(4, 4, dtype=torch.bool)
  optimizer = torch.optim.Adam(visual.parameters(), lr=1e-3)
  losses = []
  for _ in range(150):
    out = visual.sequence(depth, visual.initial_hidden(4), starts)
    loss = ((out.z - target) ** 2).sum(-1).mean()
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    losses.append(loss.item())
  assert losses[-1] < 0.1 * losses[0], (losses[0], losses[-1])


class FakeDepthEnv:
  """Just what the phase-2 trainer reads from an env, with random frames."""

  num_envs = 2
  device = "cpu"

  def __init__(self, obs):
    self.obs = obs
    self.generator = torch.Generator().manual_seed(0)

  def _obs(self):
    return {
      "actor": torch.randn(2, self.obs["actor"].shape[-1], generator=self.generator),
      "privileged": torch.randn(2, 11, generator=self.generator),
      "critic": torch.randn(2, 5, generator=self.generator),
      "depth": torch.rand(2, 1, H, W, generator=self.generator),
    }

  def step(self, action):
    assert action.shape == (2, 4)
    done = torch.tensor([False, True])
    return self._obs(), torch.zeros(2), done, torch.zeros(2, dtype=torch.bool), {}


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
  trainer = _Trainer(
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
  for key, value in actor.state_dict().items():
    assert torch.equal(value, before_actor[key]), key
  assert any(
    not torch.equal(v, before_visual[k]) for k, v in visual.state_dict().items()
  )


def test_deployable_forward_needs_only_proprio_depth_and_state():
  obs, actor, _ = make_models()
  policy = DeployablePolicy(VisualAdaptationModule(), actor)
  assert list(inspect.signature(policy.forward).parameters) == [
    "proprio",
    "depth",
    "hidden",
  ]
  assert not any(name.startswith("encoder") for name, _ in policy.named_parameters())
  proprio = obs["actor"][:2]
  action, hidden, *aux = policy(
    proprio, torch.rand(2, 1, H, W), torch.zeros(2, HIDDEN_DIM)
  )
  assert action.shape == (2, 4) and hidden.shape == (2, HIDDEN_DIM)
  assert [a.shape[-1] for a in aux] == [3, 3, 2, 2]
  # Same action as the actor on the same latent.
  z = policy.visual.step(torch.rand(2, 1, H, W), torch.zeros(2, HIDDEN_DIM)).z
  torch.testing.assert_close(
    policy.mlp(torch.cat([policy.obs_normalizer(proprio), z], -1)),
    actor.action_mean(proprio, z),
  )


@pytest.mark.slow
def test_distill_smoke_writes_a_deployable_checkpoint(distilled_run):
  data = load_checkpoint(distilled_run / "phase2" / "final.pt")
  assert "visual_state_dict" in data and data["infos"]["dribblelab"]["finished"]
  stage3 = load_checkpoint(distilled_run / "stage3" / "final.pt")
  for key, value in stage3["actor_state_dict"].items():
    assert torch.equal(data["actor_state_dict"][key], value)
  assert list((distilled_run / "phase2").glob("events.out.tfevents.*"))


@pytest.mark.slow
def test_distill_resume_continues_from_the_last_checkpoint(distilled_run, monkeypatch):
  from dribblelab.train import distill as distill_module

  phase2 = distilled_run / "phase2"
  (phase2 / "final.pt").unlink()
  (phase2 / "model_2.pt").unlink()
  seen = []
  original = distill_module._Trainer.iteration

  def spy(self, obs, mix):
    seen.append(mix)
    return original(self, obs, mix)

  monkeypatch.setattr(distill_module._Trainer, "iteration", spy)
  distill(
    DistillConfig(run_dir=distilled_run, preset="smoke", device="cpu", resume=True)
  )
  assert len(seen) == 1  # only iteration 2 was left
  assert seen[0] == pytest.approx(0.5 * (1 - 2 / 200))


def test_distill_bad_inputs(tmp_path):
  with pytest.raises(DribbleError, match="does not exist"):
    distill(DistillConfig(run_dir=tmp_path / "none", device="cpu"))
  with pytest.raises(DribbleError, match="must be positive"):
    distill(DistillConfig(run_dir=tmp_path, iterations=0, device="cpu"))
  assert not (tmp_path / "phase2").exists()


@pytest.mark.slow
def test_visual_module_of_another_architecture_is_refused(distilled_run, tmp_path):
  from dribblelab.train.distill import load_visual

  data = load_checkpoint(distilled_run / "phase2" / "final.pt")
  data["visual_state_dict"]["cnn.conv.0.weight"] = torch.zeros(8, 1, 5, 5)
  with pytest.raises(DribbleError, match="another architecture"):
    load_visual(data, tmp_path / "x.pt", "cpu")
