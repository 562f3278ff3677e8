"""The robust fine-tune with a frozen phase-2 module in the loop: the actor's
privileged inputs are the module's estimate from depth, the head is aimed from it,
and the fine-tune keeps the encoder the module was trained for."""

from __future__ import annotations

import copy

import pytest
import torch
from conftest import run_with_stages_0_and_3
from mjlab.envs import mdp as envs_mdp

from dribblelab.checkpoints import DribbleError, atomic_save, load_checkpoint
from dribblelab.configs import TrainConfig
from dribblelab.policy.visual import privileged_estimate
from dribblelab.sim import env as sim_env
from dribblelab.sim.mujoco_c import on_all_cores
from dribblelab.tasks.dribble.env_cfg import (
  DEPTH_FAR_M,
  DEPTH_NEAR_M,
  DEPTH_SENSOR,
  HEAD_JOINTS,
  set_module_in_loop,
)
from dribblelab.tasks.dribble.mdp import observations
from dribblelab.tasks.dribble.stages import ROBUST_MODULE_TASK_ID, ROBUST_TASK_ID


@pytest.fixture(scope="module")
def module_path(distilled_run):
  return distilled_run / "phase2" / "final.pt"


@pytest.fixture(scope="module")
def loop_env(module_path):
  cfg = sim_env.task_cfg(ROBUST_MODULE_TASK_ID)
  set_module_in_loop(cfg, str(module_path))
  env = sim_env.build_env(cfg, 2, "cpu", "mujoco", seed=3)
  env.reset()
  yield env
  env.close()


def _frame(env) -> tuple[torch.Tensor, torch.Tensor]:
  """The depth frame and head angles the module reads, computed independently."""
  depth = observations.depth_image(env, DEPTH_SENSOR, DEPTH_NEAR_M, DEPTH_FAR_M)
  # The term's own entity config, resolved to the head's joints when it was built.
  term_cfg = env.observation_manager.get_term_cfg("privileged", "module_estimate")
  head_joints = term_cfg.params["head_joints"]
  assert tuple(head_joints.joint_names) == tuple(HEAD_JOINTS.joint_names)
  angles = envs_mdp.joint_pos_rel(env, asset_cfg=head_joints)
  assert angles.shape == (env.num_envs, 2)
  return depth, angles


def test_the_actor_reads_the_modules_estimate_of_each_frame(loop_env):
  env = loop_env
  term = env.observation_manager.get_term_cfg("privileged", "module_estimate").func
  head = env.action_manager.get_term("head")
  # The same module on the same threads (all cores, as the term runs it on
  # MuJoCo C): the same frames must then give the same numbers, bit for bit.
  reference = copy.deepcopy(term.module)
  reference.step = on_all_cores(reference.step)
  obs, _ = env.reset()
  out = reference.step(*_frame(env), reference.initial_hidden(env.num_envs))
  assert torch.equal(obs["privileged"], privileged_estimate(out))
  hidden = out.hidden
  action = torch.zeros(env.num_envs, env.action_manager.total_action_dim)
  for step in range(5):
    if step == 3:  # an episode ends outside a step: its module state starts afresh
      before = term.hidden[1].clone()
      obs, _ = env.reset(env_ids=torch.tensor([0]))
      first = reference.step(*(x[:1] for x in _frame(env)), torch.zeros(1, 256))
      assert torch.equal(obs["privileged"][0], privileged_estimate(first)[0])
      # The other env does not read this step's frame twice.
      assert torch.equal(term.hidden[1], before)
      hidden[0] = first.hidden[0]
      continue
    if step == 4:  # env 1's episode times out inside this step and restarts
      env.episode_length_buf[1] = env.max_episode_length - 1
    obs, _, terminated, timed_out, _ = env.step(action)
    ended = terminated | timed_out
    assert ended.tolist() == [False, step == 4]
    hidden = hidden * (~ended).float().unsqueeze(-1)
    out = reference.step(*_frame(env), hidden)
    hidden = out.hidden
    assert torch.equal(obs["privileged"], privileged_estimate(out))
    # The head aims at the module's ball estimate where it sees the ball.
    assert torch.equal(head._estimate_b, out.aux["ball_pos"])
    assert torch.equal(head._visible, out.ball_visible[..., 0] > 0.0)
  # Asking for the observations again does not advance the module.
  state = term.hidden.clone()
  again = env.observation_manager.compute()
  assert torch.equal(again["privileged"], obs["privileged"])
  assert torch.equal(term.hidden, state)
  assert "depth" not in obs  # no frames stored in the rollout


def test_the_fine_tune_trains_the_actor_on_the_estimate_and_keeps_the_encoder(
  smoke_run, module_path, tmp_path
):
  from dribblelab.train.phase1 import train_stage

  run = run_with_stages_0_and_3(smoke_run, tmp_path / "run")
  common = dict(stage="robust", run_dir=run, preset="smoke", device="cpu")
  final = train_stage(TrainConfig(**common, module_in_loop=module_path))
  data = load_checkpoint(final)
  meta = data["infos"]["dribblelab"]
  assert meta["task_id"] == ROBUST_MODULE_TASK_ID
  assert meta["config"]["module_in_loop"] == str(module_path)
  before = load_checkpoint(run / "stage3" / "final.pt")["actor_state_dict"]
  after = data["actor_state_dict"]
  encoder = [key for key in before if key.startswith("encoder.")]
  assert encoder and all(torch.equal(before[k], after[k]) for k in encoder)
  assert not torch.equal(before["mlp.0.weight"], after["mlp.0.weight"])
  # Resumed, it must keep its module and its avoidance variant.
  with pytest.raises(DribbleError, match="--module-in-loop"):
    train_stage(TrainConfig(**common, resume=True, iterations=4))
  with pytest.raises(DribbleError, match="--avoidance paper"):
    train_stage(
      TrainConfig(
        **common,
        module_in_loop=module_path,
        avoidance="firm",
        resume=True,
        iterations=4,
      )
    )


def test_the_loop_fine_tunes_an_actor_of_another_encoder(
  smoke_run, distilled_run, module_path, tmp_path
):
  """The loop hands the actor the module's estimate, which the actor's own encoder
  maps to its latent: a module distilled beside another encoder's actor drives it
  (issue 25: an actor whose stages 2-3 were retrained)."""
  from dribblelab.train.phase1 import train_stage

  run = run_with_stages_0_and_3(smoke_run, tmp_path / "run")
  other = distilled_run / "stage0" / "final.pt"  # not the module's actor's encoder
  before = load_checkpoint(other)["actor_state_dict"]
  smoke = load_checkpoint(run / "stage3" / "final.pt")["actor_state_dict"]
  encoder = [key for key in before if key.startswith("encoder.")]
  assert encoder and not all(torch.equal(before[k], smoke[k]) for k in encoder)
  final = train_stage(
    TrainConfig(
      stage="robust",
      run_dir=run,
      preset="smoke",
      device="cpu",
      module_in_loop=module_path,
      init=other,
    )
  )
  after = load_checkpoint(final)["actor_state_dict"]
  assert all(torch.equal(before[k], after[k]) for k in encoder)
  assert not torch.equal(before["mlp.0.weight"], after["mlp.0.weight"])


def test_module_in_loop_is_refused_where_it_does_not_apply(
  smoke_run, module_path, tmp_path
):
  from dribblelab.train.phase1 import train_stage

  run = run_with_stages_0_and_3(smoke_run, tmp_path / "run")
  common = dict(run_dir=run, preset="smoke", device="cpu")
  with pytest.raises(DribbleError, match="robust fine-tune only"):
    train_stage(TrainConfig(stage=3, module_in_loop=module_path, **common))
  with pytest.raises(DribbleError, match="pass one of them"):
    train_stage(
      TrainConfig(
        stage="robust", module_in_loop=module_path, phantom_share=0.2, **common
      )
    )
  with pytest.raises(DribbleError, match="does not exist"):
    train_stage(
      TrainConfig(stage="robust", module_in_loop=tmp_path / "none.pt", **common)
    )
  with pytest.raises(DribbleError, match="not a phase-2 checkpoint"):
    train_stage(
      TrainConfig(stage="robust", module_in_loop=run / "stage3" / "final.pt", **common)
    )
  ego = load_checkpoint(module_path)
  ego["infos"]["dribblelab"]["config"]["module_ego_motion"] = True
  atomic_save(ego, tmp_path / "ego.pt")
  with pytest.raises(DribbleError, match="reads the robot's own motion"):
    train_stage(
      TrainConfig(stage="robust", module_in_loop=tmp_path / "ego.pt", **common)
    )
  assert not (run / "robust").exists()  # nothing written by a refused request
  with pytest.raises(DribbleError, match="only to the task"):
    set_module_in_loop(sim_env.task_cfg(ROBUST_TASK_ID), str(module_path))
