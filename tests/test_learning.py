"""What the learner is taught: finishing beats stalling, inherited normalisers stay
sane, the teacher ignores obstacles, and the pull toward a far ball is usable."""

from __future__ import annotations

import inspect
from types import SimpleNamespace

import pytest
import torch
from scenes import reset_with, scene
from tensordict import TensorDict
from test_phase1 import make_models

from dribblelab.policy.actor import OBSTACLE_TERMS, PRIVILEGED_LAYOUT, privileged_slice
from dribblelab.tasks.dribble.stages import SUCCESS_RADIUS
from dribblelab.train.phase1 import TrainConfig, train_stage

HOLD_SHORT_M = 0.8
"""Where the stalling robot keeps the ball: just outside the 0.75 m success radius."""


def _zero_actions(env) -> torch.Tensor:
  return torch.zeros(env.num_envs, env.unwrapped.action_manager.total_action_dim)


def _constant_critic(obs: TensorDict, value: float):
  """An rsl_rl critic that values every state at ``value``."""
  from rsl_rl.models import MLPModel

  critic = MLPModel(obs, {"critic": ["critic"]}, "critic", 1, hidden_dims=(32,))
  with torch.no_grad():
    critic.mlp[-1].weight.zero_()
    critic.mlp[-1].bias.fill_(value)
  return critic


@pytest.fixture(scope="module")
def stage1_env():
  """Stage 1 on MuJoCo C, wrapped for rsl_rl as training wraps it."""
  from conftest import build_env
  from mjlab.rl import RslRlVecEnvWrapper

  env = RslRlVecEnvWrapper(build_env("Dribble-T1-Stage1", 2, play=False, sim="mujoco"))
  yield env
  env.close()


def test_privileged_layout_names_the_task_terms(stage1_env):
  manager = stage1_env.unwrapped.observation_manager
  names = manager.active_terms["privileged"]
  dims = [d[-1] for d in manager.group_obs_term_dim["privileged"]]
  assert dict(zip(names, dims, strict=True)) == PRIVILEGED_LAYOUT
  assert privileged_slice("obstacle_vel") == slice(8, 10)


def test_finishing_beats_holding_the_ball_short_under_ppo_targets(stage1_env):
  """Env 0: the ball rolls in 1 cm outside the success radius and finishes on the
  first step. Env 1: the ball lies 0.8 m short and the robot stands behind it.

  The critic values every state at what holding is worth, r_hold / (1 - gamma):
  the fixed point of PPO's targets for a robot that holds until the time-out, which
  rsl_rl bootstraps. Finishing must earn more than that under the same targets."""
  from rsl_rl.storage import RolloutStorage

  from dribblelab.eval.signals import outcome_of
  from dribblelab.policy.build import build_actor
  from dribblelab.tasks.dribble.rl_cfg import dribble_runner_cfg
  from dribblelab.train.dagger import DaggerPPO

  env = stage1_env
  target = (4.0, 0.0)
  rolling_from = target[0] - SUCCESS_RADIUS - 0.01
  short = target[0] - HOLD_SHORT_M
  reset_with(
    env.unwrapped,
    [
      scene(robot_xy=(rolling_from - 0.4, 0.0), ball_xy=(rolling_from, 0.0)),
      scene(robot_xy=(short - 0.4, 0.0), ball_xy=(short, 0.0)),
    ],
  )
  rolling = torch.tensor([[1.5, 0.0, 0.0, 0.0, 0.0, 0.0]])  # [1, 6] lin, ang
  env.unwrapped.scene["ball"].write_root_link_velocity_to_sim(
    rolling, env_ids=torch.tensor([0])
  )

  steps, obs = [], env.get_observations()
  for _ in range(4):
    next_obs, rewards, dones, extras = env.step(_zero_actions(env))
    if not steps:
      assert outcome_of(env.unwrapped, 0) == "success"  # evaluation's reading
      assert bool(dones[0]) and not bool(dones[1])
    # mjlab reuses its buffers from step to step.
    time_outs = {"time_outs": extras["time_outs"].clone()}
    next_obs = next_obs.clone()
    steps.append((obs, next_obs, rewards.clone(), dones.clone(), time_outs))
    obs = next_obs

  cfg = dribble_runner_cfg().algorithm
  r_hold = torch.stack([rewards[1] for _, _, rewards, _, _ in steps]).mean().item()
  v_hold = r_hold / (1.0 - cfg.gamma)
  assert v_hold > 10.0, f"holding the ball short should pay ~0.15/step, got {r_hold}"

  num_actions = env.unwrapped.action_manager.total_action_dim
  storage = RolloutStorage("rl", 2, len(steps), obs, [num_actions], "cpu")
  alg = DaggerPPO(
    build_actor(obs, num_actions),
    _constant_critic(obs, v_hold),
    storage,
    gamma=cfg.gamma,
    lam=cfg.lam,
  )
  for step_obs, next_obs, rewards, dones, extras in steps:
    alg.act(step_obs)
    alg.process_env_step(next_obs, rewards, dones, extras)
  alg.compute_returns(obs)
  finish, hold = alg.storage.returns[0, :, 0].tolist()
  assert hold == pytest.approx(v_hold, rel=0.05)
  assert finish > hold


@pytest.fixture(scope="module")
def stage1_run(tmp_path_factory):
  """Stages 0 and 1 for one iteration each, on MuJoCo C."""
  run_dir = tmp_path_factory.mktemp("runs") / "tiny"
  for stage in (0, 1):
    train_stage(_tiny(stage, run_dir))
  return run_dir


def _tiny(stage: int, run_dir, **kwargs) -> TrainConfig:
  """One iteration of 4 envs x 16 steps."""
  return TrainConfig(
    stage=stage,
    run_dir=run_dir,
    preset="smoke",
    sim="mujoco",
    device="cpu",
    num_envs=4,
    iterations=1,
    num_steps_per_env=16,
    **kwargs,
  )


CRITIC_INPUT_BOUND = 10.0
"""Largest |normalised critic input| allowed in stage 2's first iteration. Every
input has been seen varying or is in metres, m/s or 0/1 with unit variance; without
the fix a 1-4 m blocker enters as over 200 (measured: 4.7 with it, 228 without)."""


def test_stage2_from_stage1_normalises_every_critic_input_sanely(
  stage1_run, tmp_path, monkeypatch
):
  """Stage 2 (a static blocker in every scene) from a stage-1 checkpoint whose
  critic normaliser has seen no obstacle, with a paper-scale sample count."""
  from dribblelab.checkpoints import (
    atomic_save,
    final_checkpoint,
    load_checkpoint,
  )
  from dribblelab.train.runner import DribbleRunner

  data = load_checkpoint(final_checkpoint(stage1_run, 1))
  # The count after paper-scale stages 0-1: 4096 envs x 24 steps x 5500 iterations.
  data["critic_state_dict"]["obs_normalizer.count"].fill_(int(5.4e8))
  init = tmp_path / "stage1_long.pt"
  atomic_save(data, init)

  largest: list[float] = []
  learn = DribbleRunner.learn

  def learn_and_watch(self, *args, **kwargs):
    def record(module, inputs, output):
      largest.append(output.abs().max().item())

    self.alg.critic.obs_normalizer.register_forward_hook(record)
    return learn(self, *args, **kwargs)

  monkeypatch.setattr(DribbleRunner, "learn", learn_and_watch)
  train_stage(_tiny(2, stage1_run, init=init))
  assert largest
  assert max(largest) < CRITIC_INPUT_BOUND


def test_widening_keeps_seen_statistics_and_the_output_on_old_states():
  from rsl_rl.modules import EmpiricalNormalization

  from dribblelab.train.phase1 import widen_unseen_inputs

  model = SimpleNamespace(obs_normalizer=EmpiricalNormalization(3))
  seen = torch.tensor([[0.0, 5.0, 1.0], [2.0, 5.0, 1.0]])  # dims 1, 2 constant
  model.obs_normalizer.update(seen)
  before = model.obs_normalizer(seen)
  assert widen_unseen_inputs(model) == 2
  torch.testing.assert_close(model.obs_normalizer(seen), before)
  assert model.obs_normalizer.std.tolist() == [1.0, 1.0, 1.0]
  assert model.obs_normalizer.mean.tolist() == [1.0, 5.0, 1.0]


def test_teacher_action_ignores_the_obstacle_inputs():
  """The imitation loss is the same whatever the obstacle inputs; not the ball's."""
  from dribblelab.train.dagger import ImitationTerm

  obs, student, _ = make_models(seed=0)
  _, teacher, _ = make_models(seed=1)
  term = ImitationTerm(teacher, coef=1.0)
  moved = obs.clone()
  generator = torch.Generator().manual_seed(3)
  for name in OBSTACLE_TERMS:
    cut = privileged_slice(name)
    moved["privileged"][:, cut] = torch.randn(
      moved["privileged"][:, cut].shape, generator=generator
    )
  student(obs, stochastic_output=True)
  fixed_student = SimpleNamespace(output_mean=student.output_mean.detach())
  losses = [
    term.compute_loss(fixed_student, SimpleNamespace(observations=o), len(o))
    for o in (obs, moved)
  ]
  torch.testing.assert_close(losses[0], losses[1])
  ball_moved = obs.clone()
  ball_moved["privileged"][:, privileged_slice("ball_pos")] += 1.0
  still_seen = term.compute_loss(
    fixed_student, SimpleNamespace(observations=ball_moved), len(obs)
  )
  assert not torch.allclose(still_seen, losses[0])


class _MockEnv:
  """Just what the robot-ball distance needs: a robot at the origin and a ball."""

  def __init__(self, distances: list[float]) -> None:
    self.num_envs, self.device, self.step_dt = len(distances), "cpu", 0.02
    self.robot = SimpleNamespace(
      data=SimpleNamespace(root_link_pos_w=torch.zeros(self.num_envs, 3))
    )
    self.ball = SimpleNamespace(data=SimpleNamespace(root_link_pos_w=None))
    self.scene = {"robot": self.robot, "ball": self.ball}
    self.place(distances)

  def place(self, distances: list[float]) -> None:
    pos = torch.zeros(self.num_envs, 3)
    pos[:, 0] = torch.tensor(distances)
    self.ball.data.root_link_pos_w = pos


ACTION_RATE_NOISE = 0.1 * 0.02 * 21 * 2 * 0.25
"""Action-rate penalty per step of exploration noise (std 0.5 on 21 joints)."""


def test_approaching_a_far_ball_pays_what_exploration_noise_costs():
  """Walking at 0.5 m/s toward a ball 1-3 m away earns, per step, more than standing
  still by at least the action-rate penalty of exploration noise."""
  from dribblelab.tasks.dribble.env_cfg import _rewards

  cfg = _rewards()["robot_ball_distance"]
  distances = [1.0, 2.0, 3.0, 1.0, 2.0, 3.0]  # the last three stand still
  env = _MockEnv(distances)
  # A class term is built once with its config, as mjlab's managers build it.
  term = cfg.func(cfg=cfg, env=env) if inspect.isclass(cfg.func) else cfg.func
  step = 0.5 * env.step_dt  # [m] at 0.5 m/s
  for k in range(3):
    env.place([d - k * step for d in distances[:3]] + distances[3:])
    paid = term(env, **cfg.params) * cfg.weight * env.step_dt  # [B]
  gain = paid[:3] - paid[3:]
  assert torch.all(gain >= ACTION_RATE_NOISE), gain
