"""Phase 1: the imitation term, DAgger-PPO, stage training, resume, bad input."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
import torch
from rsl_rl.algorithms import PPO
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

from dribblelab.checkpoints import (
  DribbleError,
  final_checkpoint,
  load_checkpoint,
  resume_point,
)
from dribblelab.policy.actor import PrivilegedEncoderModel
from dribblelab.train.dagger import (
  DaggerPPO,
  ImitationTerm,
  imitation_loss,
  without_obstacle,
)
from dribblelab.train.phase1 import (
  FRESH_LEARNING_RATE,
  PRESETS,
  TrainConfig,
  inherited_learning_rate,
  resolve_stage,
  runner_cfg_dict,
  train_stage,
)

NUM_ENVS, STEPS, PROPRIO, PRIV, ACTIONS = 8, 6, 10, 11, 4


def fake_obs(generator: torch.Generator) -> TensorDict:
  return TensorDict(
    {
      "actor": torch.randn(NUM_ENVS, PROPRIO, generator=generator),
      "privileged": torch.randn(NUM_ENVS, PRIV, generator=generator),
      "critic": torch.randn(NUM_ENVS, 5, generator=generator),
    },
    batch_size=[NUM_ENVS],
  )


def make_models(seed: int = 0):
  torch.manual_seed(seed)
  obs = fake_obs(torch.Generator().manual_seed(0))
  groups = {"actor": ["actor", "privileged"], "critic": ["critic"]}
  dist = {"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "scalar"}
  actor = PrivilegedEncoderModel(
    obs, groups, "actor", ACTIONS, hidden_dims=(32,), distribution_cfg=dist
  )
  from rsl_rl.models import MLPModel

  critic = MLPModel(obs, groups, "critic", 1, hidden_dims=(32,))
  return obs, actor, critic


def make_alg(cls, actor, critic, obs, **kwargs):
  storage = RolloutStorage("rl", NUM_ENVS, STEPS, obs, [ACTIONS], "cpu")
  return cls(
    actor, critic, storage, num_learning_epochs=2, num_mini_batches=2, **kwargs
  )


def fill_and_update(alg, seed: int = 1) -> dict[str, float]:
  generator = torch.Generator().manual_seed(seed)
  torch.manual_seed(seed)
  for _ in range(STEPS):
    obs = fake_obs(generator)
    alg.act(obs)
    rewards = torch.randn(NUM_ENVS, generator=generator)
    alg.process_env_step(obs, rewards, torch.zeros(NUM_ENVS, dtype=torch.bool), {})
  alg.compute_returns(fake_obs(generator))
  torch.manual_seed(seed)  # the same minibatch permutation for every algorithm
  return alg.update()


def test_imitation_loss_is_the_formula():
  student = torch.tensor([[1.0, 2.0], [0.0, -1.0]])
  teacher = torch.tensor([[0.0, 0.0], [1.0, 1.0]])
  # (1 + 4 + 1 + 4) / 2 samples
  assert imitation_loss(student, teacher).item() == pytest.approx(5.0)


def test_imitation_term_on_a_minibatch_and_its_gradients():
  obs, student, _ = make_models(seed=0)
  _, teacher, _ = make_models(seed=1)
  term = ImitationTerm(teacher, coef=0.5)
  student(obs, stochastic_output=True)

  class Batch:
    observations = obs

  loss = term.compute_loss(student, Batch(), NUM_ENVS)
  with torch.no_grad():
    # The teacher reads the minibatch with the obstacle masked as absent.
    expected = ((student(obs) - teacher(without_obstacle(obs))) ** 2).sum(-1).mean()
  assert loss.item() == pytest.approx(expected.item(), rel=1e-6)
  loss.backward()
  assert any(
    p.grad is not None and p.grad.abs().sum() > 0 for p in student.parameters()
  )
  assert all(p.grad is None for p in teacher.parameters())
  assert not any(p.requires_grad for p in teacher.parameters())


def test_lambda_zero_update_equals_plain_ppo_and_teacher_never_changes():
  obs, actor, critic = make_models(seed=0)
  _, teacher, _ = make_models(seed=1)
  plain = make_alg(PPO, copy.deepcopy(actor), copy.deepcopy(critic), obs)
  dagger0 = make_alg(
    DaggerPPO, copy.deepcopy(actor), copy.deepcopy(critic), obs, imitation_coef=0.0
  )
  dagger0.set_teacher(copy.deepcopy(teacher))
  dagger1 = make_alg(
    DaggerPPO, copy.deepcopy(actor), copy.deepcopy(critic), obs, imitation_coef=1.0
  )
  dagger1.set_teacher(copy.deepcopy(teacher))
  teacher_before = copy.deepcopy(dagger1.teacher.state_dict())
  fill_and_update(plain)
  losses = fill_and_update(dagger0)
  fill_and_update(dagger1)
  assert "imitation" in losses and losses["imitation"] > 0
  for a, b in zip(plain.actor.parameters(), dagger0.actor.parameters(), strict=True):
    assert torch.equal(a, b)
  assert any(
    not torch.equal(a, b)
    for a, b in zip(plain.actor.parameters(), dagger1.actor.parameters(), strict=True)
  )
  for key, value in dagger1.teacher.state_dict().items():
    assert torch.equal(value, teacher_before[key])


@pytest.mark.slow
def test_smoke_curriculum_leaves_four_stage_checkpoints(smoke_run):
  for stage in range(4):
    data = load_checkpoint(final_checkpoint(smoke_run, stage))
    meta = data["infos"]["dribblelab"]
    assert meta["stage"] == stage and meta["finished"] is True
    assert meta["iteration"] == 1  # two iterations: 0 and 1
    assert list((smoke_run / f"stage{stage}").glob("events.out.tfevents.*"))
    # Quiet by default: the manager tables and rsl_rl's blocks went to the log.
    log = (smoke_run / f"stage{stage}" / "train.log").read_text()
    assert "Base Environment" in log and "Learning iteration 1/2" in log


def test_a_quiet_run_prints_one_line_per_block(tmp_path, capsys):
  from types import SimpleNamespace

  from dribblelab.train.runner import _quietly

  def log(**kwargs):
    print(f"the full block of iteration {kwargs['it']}")
    logger.tot_time += 2.0

  logger = SimpleNamespace(log=log, tot_time=0.0, rewbuffer=[1.0, 2.0], lenbuffer=[40])
  quiet = _quietly(logger, tmp_path / "train.log")
  for it in range(5, 25):
    quiet(it=it, start_it=5, total_it=25)
  lines = capsys.readouterr().out.splitlines()
  # The first iteration, every tenth and the last; the ETA from the mean time.
  assert lines == [
    "[dribble] iteration 6/25, mean reward 1.50, episode length 40, ETA 0:00:38",
    "[dribble] iteration 10/25, mean reward 1.50, episode length 40, ETA 0:00:30",
    "[dribble] iteration 20/25, mean reward 1.50, episode length 40, ETA 0:00:10",
    "[dribble] iteration 25/25, mean reward 1.50, episode length 40, ETA 0:00:00",
  ]
  log_text = (tmp_path / "train.log").read_text()
  assert log_text.count("the full block") == 20


@pytest.mark.slow
def test_stage_initialisation_loads_the_previous_weights(
  smoke_run, tmp_path, monkeypatch
):
  from dribblelab.train import runner as runner_module

  seen = {}

  def record_instead_of_learning(
    self, num_learning_iterations, init_at_random_ep_len=False
  ):
    seen["actor"] = copy.deepcopy(self.alg.get_policy().state_dict())
    seen["teacher"] = copy.deepcopy(self.alg.teacher.state_dict())

  monkeypatch.setattr(runner_module.DribbleRunner, "learn", record_instead_of_learning)
  train_stage(
    TrainConfig(
      stage=2,
      run_dir=tmp_path / "run",
      init=final_checkpoint(smoke_run, 1),
      teacher=final_checkpoint(smoke_run, 0),
      device="cpu",
      preset="smoke",
    )
  )
  previous = load_checkpoint(final_checkpoint(smoke_run, 1))["actor_state_dict"]
  teacher = load_checkpoint(final_checkpoint(smoke_run, 0))["actor_state_dict"]
  for key, value in previous.items():
    assert torch.equal(seen["actor"][key], value), key
  for key, value in teacher.items():
    assert torch.equal(seen["teacher"][key], value), key


def test_resume_goes_on_from_a_final_checkpoint_past_the_last_interval(tmp_path):
  """A run finished at iteration 399 with its last interval save at 390: extended
  with --resume and a larger budget, it goes on from final.pt, not 9 iterations
  back (which would also train those again and overwrite the finished final.pt)."""
  actor = {"w": torch.zeros(1)}
  torch.save({"actor_state_dict": actor, "iter": 390}, tmp_path / "model_390.pt")
  torch.save({"actor_state_dict": actor, "iter": 380}, tmp_path / "model_380.pt")
  assert resume_point(tmp_path, True, False, "phase 2") == tmp_path / "model_390.pt"
  torch.save({"actor_state_dict": actor, "iter": 399}, tmp_path / "final.pt")
  assert resume_point(tmp_path, True, False, "phase 2") == tmp_path / "final.pt"
  # A final.pt of an earlier run, older than the interval checkpoints: not it.
  torch.save({"actor_state_dict": actor, "iter": 100}, tmp_path / "final.pt")
  assert resume_point(tmp_path, True, False, "phase 2") == tmp_path / "model_390.pt"


@pytest.mark.slow
def test_resume_continues_at_the_right_iteration_with_the_optimizer_state(
  tmp_path, monkeypatch
):
  from dribblelab.train import runner as runner_module

  run = tmp_path / "run"
  train_stage(
    TrainConfig(stage=0, run_dir=run, iterations=3, device="cpu", preset="smoke")
  )
  stage0 = run / "stage0"
  # As if killed with kill -9 after the checkpoint of iteration 1.
  (stage0 / "final.pt").unlink()
  (stage0 / "model_2.pt").unlink()
  saved = load_checkpoint(stage0 / "model_1.pt")["optimizer_state_dict"]
  original_learn = runner_module.DribbleRunner.learn
  seen = {}

  def spy(self, num_learning_iterations, init_at_random_ep_len=False):
    seen["start"] = self.current_learning_iteration
    seen["remaining"] = num_learning_iterations
    seen["optimizer"] = copy.deepcopy(self.alg.optimizer.state_dict())
    result = original_learn(self, num_learning_iterations, init_at_random_ep_len)
    seen["episode_lengths"] = self.env.unwrapped.episode_length_buf.clone()
    return result

  monkeypatch.setattr(runner_module.DribbleRunner, "learn", spy)
  final = train_stage(
    TrainConfig(stage=0, run_dir=run, iterations=3, device="cpu", resume=True)
  )
  assert seen["start"] == 2 and seen["remaining"] == 1
  # The resumed envs start at random points of their 1,500-step episodes: after one
  # 16-step iteration from a common start, none could be past step 16.
  assert int(seen["episode_lengths"].max()) > 16
  for param_id, state in saved["state"].items():
    for key, value in state.items():
      assert torch.equal(seen["optimizer"]["state"][param_id][key], value)
  assert load_checkpoint(final)["iter"] == 2


def _no_files(path: Path) -> bool:
  return not path.exists() or not any(path.rglob("*"))


@pytest.mark.parametrize(
  "kwargs, message",
  [
    ({"stage": 5}, "unknown stage 5"),
    ({"stage": 0, "iterations": 0}, "--iterations must be positive"),
    ({"stage": 0, "num_envs": -2}, "--num-envs must be positive"),
    ({"stage": 0, "entropy_coef": -0.1}, "--entropy-coef must be >= 0"),
    ({"stage": 1}, "needs the frozen stage-0 teacher"),
    ({"stage": 0, "resume": True}, "no model_<it>.pt checkpoint"),
    ({"stage": "walk", "init": Path("missing.pt")}, "--init 'missing.pt' does not"),
    (
      {"stage": 0, "init": Path("missing.pt"), "from_scratch": True},
      "contradict each other",
    ),
    ({"stage": 2, "phantom_share": 0.2}, "robust fine-tune only"),
    ({"stage": "robust", "phantom_share": 1.5}, r"must lie in \[0, 1\]"),
  ],
)
def test_bad_requests_fail_clearly_and_write_nothing(tmp_path, kwargs, message):
  run = tmp_path / "run"
  with pytest.raises(DribbleError, match=message):
    train_stage(TrainConfig(run_dir=run, device="cpu", **kwargs))
  assert _no_files(run)


def test_the_entropy_bonus_comes_from_the_preset_unless_given(tmp_path):
  def bonus(**kwargs) -> float:
    stage = resolve_stage(TrainConfig(run_dir=tmp_path, device="cpu", **kwargs))
    return runner_cfg_dict(stage)["algorithm"]["entropy_coef"]

  assert bonus(stage="walk", preset="cpu") == PRESETS["cpu"].entropy_coef == 0.001
  assert bonus(stage=0, preset="paper") == PRESETS["paper"].entropy_coef == 0.01
  assert bonus(stage=0, preset="cpu", entropy_coef=0.02) == 0.02


def test_a_stage_from_a_checkpoint_starts_at_the_step_size_it_reached(smoke_run):
  def config(stage: str) -> dict:
    return json.loads((smoke_run / stage / "train_config.json").read_text())

  assert config("stage0")["learning_rate"] == FRESH_LEARNING_RATE
  reached = load_checkpoint(smoke_run / "stage0" / "final.pt")
  rate = reached["optimizer_state_dict"]["param_groups"][0]["lr"]
  assert rate != FRESH_LEARNING_RATE  # the adaptive schedule moved it
  assert config("stage1")["learning_rate"] == pytest.approx(rate)
  assert inherited_learning_rate({"actor_state_dict": {}}) is None


def test_corrupted_and_foreign_checkpoints_are_refused(tmp_path):
  run = tmp_path / "run"
  (run / "stage0").mkdir(parents=True)
  (run / "stage0" / "final.pt").write_bytes(b"not a checkpoint")
  with pytest.raises(DribbleError, match="not a readable PyTorch checkpoint"):
    train_stage(
      TrainConfig(stage=1, run_dir=run, init=run / "stage0" / "final.pt", device="cpu")
    )
  torch.save({"weights": 1}, run / "foreign.pt")
  with pytest.raises(DribbleError, match="holds no policy"):
    load_checkpoint(run / "foreign.pt")
  assert not (run / "stage1").exists()


@pytest.mark.slow
def test_checkpoint_of_other_sizes_is_refused(smoke_run, tmp_path):
  data = load_checkpoint(final_checkpoint(smoke_run, 0))
  data["actor_state_dict"]["encoder.0.weight"] = torch.zeros(
    128, 7
  )  # 7 privileged inputs
  bad = tmp_path / "bad.pt"
  torch.save(data, bad)
  run = tmp_path / "run"
  with pytest.raises(DribbleError, match="does not fit this task"):
    train_stage(TrainConfig(stage=1, run_dir=run, init=bad, teacher=bad, device="cpu"))
  assert not (run / "stage1" / "final.pt").exists()
  assert not list((run / "stage1").glob("model_*.pt"))


@pytest.mark.slow
def test_finished_stage_is_not_overwritten_without_overwrite(smoke_run):
  before = final_checkpoint(smoke_run, 0).stat().st_mtime_ns
  with pytest.raises(DribbleError, match="already has checkpoints"):
    train_stage(TrainConfig(stage=0, run_dir=smoke_run, device="cpu"))
  assert final_checkpoint(smoke_run, 0).stat().st_mtime_ns == before


@pytest.mark.slow
def test_resuming_a_later_stage_needs_no_init(smoke_run, tmp_path):
  import shutil

  run = tmp_path / "run"
  for stage in (0, 2):
    shutil.copytree(smoke_run / f"stage{stage}", run / f"stage{stage}")
  (run / "stage2" / "final.pt").unlink()
  (run / "stage2" / "model_1.pt").unlink()
  # stage1/final.pt (the default --init) is absent; resuming must not need it.
  final = train_stage(TrainConfig(stage=2, run_dir=run, device="cpu", resume=True))
  assert load_checkpoint(final)["iter"] == 1


@pytest.mark.slow
def test_a_distilled_checkpoint_is_refused_as_init(distilled_run, tmp_path):
  run = tmp_path / "run"
  with pytest.raises(DribbleError, match="no 'critic_state_dict'"):
    train_stage(
      TrainConfig(
        stage=1,
        run_dir=run,
        init=distilled_run / "phase2" / "final.pt",
        teacher=final_checkpoint(distilled_run, 0),
        device="cpu",
      )
    )
  assert not (run / "stage1" / "final.pt").exists()


def test_the_agent_config_names_the_teacher_and_the_start(tmp_path):
  """`algorithm.teacher_checkpoint` and `init_checkpoint`: the algorithm loads
  both itself, so mjlab's own `train` attaches the teacher as `dribble train`
  does (each process of a multi-GPU run loads its own)."""
  obs, actor, critic = make_models(seed=0)
  _, teacher, teacher_critic = make_models(seed=1)
  path = tmp_path / "stage.pt"
  torch.save(
    {
      "actor_state_dict": teacher.state_dict(),
      "critic_state_dict": teacher_critic.state_dict(),
      "iter": 7,
    },
    path,
  )
  alg = make_alg(
    DaggerPPO,
    actor,
    critic,
    obs,
    teacher_checkpoint=str(path),
    init_checkpoint=str(path),
    freeze_encoder=True,
  )
  assert alg.teacher is not None and alg.symmetry is not None
  for key, value in teacher.state_dict().items():
    assert torch.equal(alg.teacher.state_dict()[key], value)
    assert torch.equal(alg.actor.state_dict()[key], value)  # started from it
  assert not any(p.requires_grad for p in alg.teacher.parameters())
  assert not any(p.requires_grad for p in alg.actor.encoder.parameters())
  assert all(p.requires_grad for p in alg.actor.mlp.parameters())
  with pytest.raises(DribbleError, match="does not exist"):
    make_alg(DaggerPPO, actor, critic, obs, teacher_checkpoint=str(tmp_path / "no.pt"))


@pytest.mark.slow
def test_mjlabs_runner_trains_stage_1_with_the_teacher_from_its_config(
  smoke_run, tmp_path
):
  """What mjlab's `train Dribble-T1-Stage1 --agent.algorithm.teacher-checkpoint
  ...` builds: the task's registered runner and agent config, the teacher named in
  it; one iteration learns."""
  from mjlab.rl import RslRlVecEnvWrapper
  from mjlab.tasks.registry import load_rl_cfg, load_runner_cls

  from dribblelab.sim.env import build_env, task_cfg

  task = "Dribble-T1-Stage1"
  agent = load_rl_cfg(task)
  agent.algorithm.teacher_checkpoint = str(smoke_run / "stage0" / "final.pt")
  agent.algorithm.init_checkpoint = str(smoke_run / "stage0" / "final.pt")
  agent.num_steps_per_env = 4
  agent.logger = "tensorboard"
  env = RslRlVecEnvWrapper(build_env(task_cfg(task), 2, "cpu", "mujoco"))
  try:
    from dataclasses import asdict

    runner = load_runner_cls(task)(env, asdict(agent), str(tmp_path), "cpu")
    assert runner.alg.teacher is not None
    runner.learn(num_learning_iterations=1)
    assert (tmp_path / "model_0.pt").is_file()
  finally:
    env.close()
