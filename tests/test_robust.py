"""The robust fine-tune of stage 3: the perturbed privileged inputs, the frozen
encoder, and phase 2's module paired with the fine-tuned actor."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
from conftest import run_with_stages_0_and_3

from dribblelab.checkpoints import DribbleError, load_checkpoint
from dribblelab.configs import DistillConfig, TrainConfig
from dribblelab.policy.build import latent_source_of
from dribblelab.policy.visual import VisualAdaptationModule
from dribblelab.sim.env import task_cfg
from dribblelab.spec import (
  BALL_POS,
  BALL_VEL,
  OBSTACLE_POS,
  OBSTACLE_PRESENT,
  OBSTACLE_VEL,
)
from dribblelab.tasks.dribble.env_cfg import set_phantom_share
from dribblelab.tasks.dribble.mdp.privileged_errors import (
  PrivilegedErrors,
  perturbed_privileged,
)
from dribblelab.tasks.dribble.stages import ROBUST_TASK_ID, stage_task_id

NUM = 4000


def _term(errors: PrivilegedErrors) -> perturbed_privileged:
  cfg = SimpleNamespace(params={"errors": errors})
  env = SimpleNamespace(num_envs=NUM, device="cpu")
  return perturbed_privileged(cfg, env)  # type: ignore[arg-type]


def _truth(present: bool) -> torch.Tensor:
  truth = torch.zeros(NUM, 11)
  truth[:, BALL_POS] = torch.tensor([0.4, 0.1, -0.5])
  truth[:, BALL_VEL] = torch.tensor([0.6, 0.0, 0.0])
  if present:
    truth[:, OBSTACLE_POS] = torch.tensor([1.5, -0.2])
    truth[:, OBSTACLE_VEL] = torch.tensor([0.2, 0.1])
    truth[:, OBSTACLE_PRESENT] = 1.0
  return truth


def _norms(diff: torch.Tensor) -> float:
  return float(diff.norm(dim=-1).mean())


def test_default_errors_have_the_modules_sizes_and_kinds():
  torch.manual_seed(0)
  term = _term(PrivilegedErrors())
  truth = _truth(present=True)
  seen = term.perturb(truth)
  reported = seen[:, OBSTACLE_PRESENT].squeeze(-1) == 1.0
  # Mean error norms in the ranges the shipped module showed (Table 3).
  assert 0.04 <= _norms(seen[:, BALL_POS] - truth[:, BALL_POS]) <= 0.08
  assert 0.11 <= _norms(seen[:, BALL_VEL] - truth[:, BALL_VEL]) <= 0.16
  obstacle = seen[reported][:, OBSTACLE_POS] - truth[reported][:, OBSTACLE_POS]
  assert 0.6 <= _norms(obstacle) <= 0.75
  # About 5% of the episodes with an obstacle miss it, in every entry.
  assert 0.03 < 1.0 - float(reported.float().mean()) < 0.07
  assert torch.all(seen[~reported][:, OBSTACLE_POS.start :] == 0.0)
  # The per-episode offset persists: two steps of one episode share it.
  again = term.perturb(truth)
  step_to_step = _norms(again[:, BALL_POS] - seen[:, BALL_POS])
  assert step_to_step < _norms(seen[:, BALL_POS] - truth[:, BALL_POS])


def test_a_phantom_obstacle_is_reported_where_there_is_none():
  torch.manual_seed(1)
  term = _term(PrivilegedErrors(phantom_share=0.5, phantom_distance=(1.0, 3.0)))
  truth = _truth(present=False)
  seen = term.perturb(truth)
  phantom = seen[:, OBSTACLE_PRESENT].squeeze(-1) == 1.0
  assert 0.45 < float(phantom.float().mean()) < 0.55
  distance = seen[phantom][:, OBSTACLE_POS].norm(dim=-1)
  assert float(distance.min()) >= 1.0 - 1e-6 and float(distance.max()) <= 3.0 + 1e-6
  assert torch.all(seen[phantom][:, OBSTACLE_VEL] == 0.0)
  assert torch.all(seen[~phantom][:, OBSTACLE_POS.start :] == 0.0)
  # The phantom stays where it is for the episode, and moves after a reset.
  assert torch.equal(term.perturb(truth)[:, OBSTACLE_POS], seen[:, OBSTACLE_POS])
  term.reset(torch.arange(NUM))
  assert not torch.equal(term.perturb(truth)[:, OBSTACLE_POS], seen[:, OBSTACLE_POS])


def test_the_phantom_share_of_the_robust_task_can_be_lowered():
  torch.manual_seed(2)
  cfg = task_cfg(ROBUST_TASK_ID)
  set_phantom_share(cfg, 0.2)
  errors = cfg.observations["privileged"].terms["perturbed"].params["errors"]
  assert errors == PrivilegedErrors(phantom_share=0.2)  # the other sizes kept
  seen = _term(errors).perturb(_truth(present=False))
  phantom = seen[:, OBSTACLE_PRESENT].squeeze(-1) == 1.0
  assert 0.17 < float(phantom.float().mean()) < 0.23
  # The registered task keeps the reference's share for the next build.
  fresh = task_cfg(ROBUST_TASK_ID).observations["privileged"].terms["perturbed"]
  assert fresh.params["errors"].phantom_share == 0.5
  with pytest.raises(DribbleError, match="robust fine-tune"):
    set_phantom_share(task_cfg(stage_task_id(3)), 0.2)


def test_zero_errors_give_the_truth():
  zero = PrivilegedErrors(
    ball_pos_bias=0.0,
    ball_pos_step=0.0,
    ball_vel_bias=0.0,
    ball_vel_step=0.0,
    obstacle_pos_bias=0.0,
    obstacle_pos_step=0.0,
    obstacle_vel_step=0.0,
    phantom_share=0.0,
    miss_share=0.0,
  )
  for present in (True, False):
    truth = _truth(present)
    assert torch.equal(_term(zero).perturb(truth), truth)
  with pytest.raises(ValueError, match="phantom_share"):
    PrivilegedErrors(phantom_share=1.5)


@pytest.fixture(scope="module")
def robust_run(smoke_run, tmp_path_factory):
  """The smoke run's stage 0 and 3 with a robust fine-tune (two iterations)."""
  from dribblelab.train.phase1 import train_stage

  run = run_with_stages_0_and_3(smoke_run, tmp_path_factory.mktemp("robust") / "run")
  train_stage(TrainConfig(stage="robust", run_dir=run, preset="smoke", device="cpu"))
  return run


def test_the_fine_tune_trains_the_actor_and_leaves_the_encoder(robust_run):
  before = load_checkpoint(robust_run / "stage3" / "final.pt")["actor_state_dict"]
  data = load_checkpoint(robust_run / "robust" / "final.pt")
  after = data["actor_state_dict"]
  meta = data["infos"]["dribblelab"]
  assert meta["stage"] == "robust" and meta["task_id"] == "Dribble-T1-Robust"
  encoder = [key for key in before if key.startswith("encoder.")]
  assert encoder and all(torch.equal(before[k], after[k]) for k in encoder)
  assert not torch.equal(before["mlp.0.weight"], after["mlp.0.weight"])


def test_phase2_continues_under_the_fine_tuned_actor(robust_run, distilled_run):
  from dribblelab.train.distill import distill

  trained = load_checkpoint(distilled_run / "phase2" / "final.pt")
  first = int(trained["iter"]) + 1
  out = robust_run / "phase2_robust"
  common = dict(
    checkpoint=robust_run / "robust" / "final.pt",
    init_visual=distilled_run / "phase2" / "final.pt",
    out_dir=out,
    preset="smoke",
    device="cpu",
  )
  with pytest.raises(DribbleError, match=f"pass at least {first}"):
    distill(DistillConfig(iterations=first - 1, **common))
  # The smoke stage 3 is not the distilled run's: another encoder.
  other = dict(common, checkpoint=distilled_run / "stage0" / "final.pt")
  with pytest.raises(DribbleError, match="another encoder's latent"):
    distill(DistillConfig(iterations=first, **other))
  assert not out.exists()

  paired = load_checkpoint(distill(DistillConfig(iterations=first, **common)))
  robust = load_checkpoint(robust_run / "robust" / "final.pt")
  assert paired["iter"] == trained["iter"]
  for key, value in trained["visual_state_dict"].items():
    assert torch.equal(paired["visual_state_dict"][key], value)
  for key, value in robust["actor_state_dict"].items():
    assert torch.equal(paired["actor_state_dict"][key], value)
  assert paired["infos"]["dribblelab"]["stage3"]["stage"] == "robust"


def test_a_module_pairs_with_another_encoders_actor_through_the_encoder(
  distilled_run, tmp_path
):
  """--latent-source encoder: the actor's own encoder reads the module's estimate,
  so --init-visual may pair a module with an actor of another encoder (a retrained
  stage 3, issue 25), its weights and the actor's carried unchanged."""
  from dribblelab.train.distill import distill

  trained = load_checkpoint(distilled_run / "phase2" / "final.pt")
  actor = distilled_run / "stage0" / "final.pt"  # another encoder
  paired = load_checkpoint(
    distill(
      DistillConfig(
        checkpoint=actor,
        init_visual=distilled_run / "phase2" / "final.pt",
        out_dir=tmp_path / "paired",
        iterations=int(trained["iter"]) + 1,
        latent_source="encoder",
        preset="smoke",
        device="cpu",
      )
    )
  )
  assert paired["iter"] == trained["iter"]
  for key, value in trained["visual_state_dict"].items():
    assert torch.equal(paired["visual_state_dict"][key], value)
  for key, value in load_checkpoint(actor)["actor_state_dict"].items():
    assert torch.equal(paired["actor_state_dict"][key], value)
  assert latent_source_of(paired, actor) == "encoder"


def test_phase2_continues_from_weights_without_optimizer_state(
  robust_run, distilled_run, tmp_path
):
  """A shipped (inference-only) module seeds a continuation: Adam starts afresh."""
  from dribblelab.shipped import inference_only
  from dribblelab.train.distill import distill

  trained = load_checkpoint(distilled_run / "phase2" / "final.pt")
  weights_only = tmp_path / "shipped-like.pt"
  torch.save(inference_only(trained), weights_only)
  first = int(trained["iter"]) + 1
  continued = load_checkpoint(
    distill(
      DistillConfig(
        checkpoint=robust_run / "robust" / "final.pt",
        init_visual=weights_only,
        out_dir=tmp_path / "phase2_more",
        iterations=first + 1,
        preset="smoke",
        device="cpu",
      )
    )
  )
  assert continued["iter"] == first
  assert "optimizer_state_dict" in continued
  assert any(
    not torch.equal(continued["visual_state_dict"][k], v)
    for k, v in trained["visual_state_dict"].items()
  ), "the continued iteration trained no weight of the module"


def test_phase2_warm_starts_from_a_module_of_another_encoder(distilled_run, tmp_path):
  """--warm-start-visual: a fresh phase 2 (iteration 0) from a module trained for
  another actor's latent, which --init-visual refuses."""
  from dribblelab.train.distill import distill

  trained = load_checkpoint(distilled_run / "phase2" / "final.pt")
  common = dict(
    checkpoint=distilled_run / "stage0" / "final.pt",  # another encoder
    warm_start_visual=distilled_run / "phase2" / "final.pt",
    out_dir=tmp_path / "phase2_warm",
    iterations=1,
    preset="smoke",
    device="cpu",
  )
  both = dict(common, init_visual=distilled_run / "phase2" / "final.pt")
  with pytest.raises(DribbleError, match="pass one of them"):
    distill(DistillConfig(**both))
  assert not (tmp_path / "phase2_warm").exists()

  warm = load_checkpoint(distill(DistillConfig(**common)))
  assert warm["iter"] == 0
  key = "cnn.conv.0.weight"
  start, after = trained["visual_state_dict"][key], warm["visual_state_dict"][key]
  fresh = VisualAdaptationModule().state_dict()[key]
  # One iteration moved the weights it started from a little, not to a fresh draw.
  assert not torch.equal(after, start)
  assert (after - start).norm() < 0.1 * (fresh - start).norm()
