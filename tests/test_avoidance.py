"""Obstacle-avoidance variants (issue 25): the detour, the proximity cost, the gated
imitation term and the obstacle-sensitivity probe, on states built by hand."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict
from test_phase1 import NUM_ENVS, make_models

from dribblelab.policy.actor import PrivilegedEncoderModel
from dribblelab.policy.build import check_matches
from dribblelab.policy.command_bend import detour_velocity
from dribblelab.policy.probe import (
  action_response,
  move_ball,
  obstacle_near,
  obstacle_sensitivity,
  remove_obstacle,
)
from dribblelab.spec import (
  BALL_COMMAND,
  BALL_POS,
  OBSTACLE_POS,
  OBSTACLE_PRESENT,
  PROPRIO_DIM,
)
from dribblelab.tasks.dribble import stages
from dribblelab.tasks.dribble.avoidance import (
  AVOIDANCE_VARIANTS,
  ROBOT_HALF_WIDTH_M,
  apply_avoidance,
)
from dribblelab.tasks.dribble.env_cfg import make_dribble_env_cfg
from dribblelab.tasks.dribble.mdp.rewards import (
  ball_toward_obstacle,
  obstacle_proximity,
  robot_ball_yaw,
  robot_way_round,
)
from dribblelab.tasks.dribble.mdp.terminations import robot_touched_blocker
from dribblelab.train.dagger import (
  DaggerPPO,
  ImitationTerm,
  with_detour_command,
  without_obstacle,
)
from dribblelab.train.phase1 import TrainConfig, resolve_stage, runner_cfg_dict


def _rows(*values: tuple[float, float]) -> torch.Tensor:
  return torch.tensor(values, dtype=torch.float32)


def test_the_detour_bends_only_blocked_commands_and_keeps_their_speed():
  ball = _rows((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
  target = _rows((4.0, 0.0), (4.0, 0.0), (4.0, 0.0), (4.0, 0.0))
  obstacle = _rows((1.5, 0.2), (1.5, 2.0), (1.5, 0.2), (1.5, -0.1))
  present = torch.tensor([True, True, False, True])
  cmd = _rows((0.6, 0.0), (0.6, 0.0), (0.6, 0.0), (0.6, 0.0))
  bent = detour_velocity(cmd, ball, target, obstacle, present, clearance=0.9)
  # Row 0: blocked, obstacle 0.2 m to the left of the line: pass it on the right,
  # toward (1.5, 0.2 - 0.9), at the commanded 0.6 m/s.
  way = torch.tensor([1.5, -0.7])
  assert torch.allclose(bent[0], 0.6 * way / way.norm(), atol=1e-6)
  # Row 1: 2 m to the side, not blocking; row 2: no obstacle. Both unchanged.
  assert torch.equal(bent[1], cmd[1]) and torch.equal(bent[2], cmd[2])
  # Row 3: obstacle to the right: pass it on the left.
  assert bent[3, 1] > 0 and math.isclose(bent[3].norm().item(), 0.6, rel_tol=1e-6)


def _proximity_env(robot_xy, ball_xy, obstacle_xy, present):
  def entity(xy):
    pos = torch.cat([torch.tensor(xy), torch.zeros(len(xy), 1)], dim=-1)
    return SimpleNamespace(data=SimpleNamespace(root_link_pos_w=pos))

  target = SimpleNamespace(
    obstacle_xy_w=torch.tensor(obstacle_xy), obstacle_present=torch.tensor(present)
  )
  robot = entity(robot_xy)
  # Facing +x: the heading frame is the world's.
  robot.data.root_link_quat_w = torch.tensor([[1.0, 0.0, 0.0, 0.0]] * len(robot_xy))
  return SimpleNamespace(
    command_manager=SimpleNamespace(get_term=lambda name: target),
    scene={"robot": robot, "ball": entity(ball_xy)},
  )


def test_the_proximity_cost_ramps_from_outer_to_inner_and_ignores_absent_obstacles():
  env = _proximity_env(
    robot_xy=[[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]],
    ball_xy=[[5.0, 5.0]] * 4,
    obstacle_xy=[[2.0, 0.0], [0.75, 0.0], [0.3, 0.0], [0.75, 0.0]],
    present=[True, True, True, False],
  )
  cost = obstacle_proximity(env, "robot", inner=0.5, outer=1.0)
  # 2 m: outside; 0.75 m: halfway; 0.3 m: inside inner, held at 1; absent: 0.
  assert torch.allclose(cost, torch.tensor([0.0, 0.5, 1.0, 0.0]))
  assert torch.equal(obstacle_proximity(env, "ball", 0.5, 1.0), torch.zeros(4))


def test_the_paper_variant_leaves_the_rewards_as_they_are_and_detour_adds_its_terms():
  paper = make_dribble_env_cfg(stages.STAGES[2])
  reference = {name: (t.weight, dict(t.params)) for name, t in paper.rewards.items()}
  apply_avoidance(paper, "paper")
  assert {n: (t.weight, dict(t.params)) for n, t in paper.rewards.items()} == reference
  assert len(reference) == 25

  detour = make_dribble_env_cfg(stages.STAGES[2])
  apply_avoidance(detour, "detour")
  variant = AVOIDANCE_VARIANTS["detour"]
  for term in ("ball_velocity_tracking", "ball_heading_tracking"):
    assert detour.rewards[term].params["detour_clearance"] == variant.detour_clearance_m
  robot = detour.rewards["robot_obstacle_proximity"]
  assert robot.weight == variant.proximity_weight < 0
  assert robot.params["inner"] > ROBOT_HALF_WIDTH_M
  assert "ball_obstacle_proximity" in detour.rewards
  with pytest.raises(KeyError, match="unknown avoidance variant"):
    apply_avoidance(detour, "sideways")


def _stage2_under(variant: str):
  cfg = make_dribble_env_cfg(stages.STAGES[2])
  apply_avoidance(cfg, variant)
  return cfg


def _assert_same_rewards(cfg, reference) -> None:
  """``cfg``'s reward table is ``reference``'s: the same terms, weights and params."""
  assert cfg.rewards.keys() == reference.rewards.keys()
  for name, term in reference.rewards.items():
    assert cfg.rewards[name].weight == term.weight
    assert cfg.rewards[name].params == term.params


def _stage2_runner_cfg(tmp_path, avoidance: str) -> dict:
  """The rsl_rl runner config of stage 2 under ``avoidance`` (resolving a stage
  only checks that its init and teacher checkpoints exist)."""
  init, teacher = tmp_path / "stage1.pt", tmp_path / "stage0.pt"
  init.touch(), teacher.touch()
  stage = resolve_stage(
    TrainConfig(
      run_dir=tmp_path / "run",
      device="cpu",
      stage=2,
      avoidance=avoidance,
      init=init,
      teacher=teacher,
    )
  )
  return runner_cfg_dict(stage)


def _assert_costs_scaled(base, scaled, factor: float) -> None:
  """Both proximity costs of ``scaled`` weigh ``factor`` times ``base``'s and
  reach their full value at the same (touching) distance."""
  for subject in ("robot", "ball"):
    name = f"{subject}_obstacle_proximity"
    assert scaled.rewards[name].weight == factor * base.rewards[name].weight
    assert scaled.rewards[name].params["inner"] == base.rewards[name].params["inner"]


def test_the_firm_variant_triples_the_costs_and_widens_the_balls_ramp():
  dagger, firm = _stage2_under("dagger"), _stage2_under("firm")
  _assert_costs_scaled(dagger, firm, 3)
  ball_dagger = dagger.rewards["ball_obstacle_proximity"].params
  ball_firm = firm.rewards["ball_obstacle_proximity"].params
  assert ball_firm["outer"] - ball_firm["inner"] == pytest.approx(0.6)
  assert ball_dagger["outer"] - ball_dagger["inner"] == pytest.approx(0.4)
  robot_firm = firm.rewards["robot_obstacle_proximity"].params
  assert robot_firm == dagger.rewards["robot_obstacle_proximity"].params


def _with_obstacles(obs: TensorDict, distances: list[float]) -> TensorDict:
  """``obs`` with obstacle i present at ``distances[i]`` ahead (inf: absent)."""
  obs = obs.clone()
  privileged = obs["privileged"]
  for row, distance in enumerate(distances):
    present = math.isfinite(distance)
    privileged[row, OBSTACLE_POS] = torch.tensor([distance if present else 0.0, 0.0])
    privileged[row, OBSTACLE_PRESENT] = 1.0 if present else 0.0
  return obs


def test_obstacle_near_reads_presence_and_distance():
  obs, _, _ = make_models()
  distances = [0.5, 1.4, 3.0, math.inf, 0.1, 2.0, 1.0, math.inf]
  near = obstacle_near(_with_obstacles(obs, distances)["privileged"], 1.5)
  assert near.tolist() == [True, True, False, False, True, False, True, False]


def test_the_gated_imitation_term_skips_samples_near_an_obstacle():
  obs, student, _ = make_models(seed=0)
  _, teacher, _ = make_models(seed=1)
  distances = [0.5, 3.0, 1.0, math.inf, 0.2, 2.5, 1.2, math.inf]
  obs = _with_obstacles(obs, distances)
  student(obs, stochastic_output=True)

  class Batch:
    observations = obs

  loss = ImitationTerm(teacher, coef=1.0, gate_m=1.5).compute_loss(
    student, Batch(), NUM_ENVS
  )
  far = torch.tensor([not (d < 1.5) for d in distances])
  with torch.no_grad():
    error = ((student(obs) - teacher(without_obstacle(obs))) ** 2).sum(-1)
  assert loss.item() == pytest.approx(error[far].mean().item(), rel=1e-6)
  ungated = ImitationTerm(teacher, coef=1.0).compute_loss(student, Batch(), NUM_ENVS)
  assert ungated.item() == pytest.approx(error.mean().item(), rel=1e-6)


def test_the_probes_are_zero_for_an_actor_blind_to_the_obstacle():
  obs, actor, _ = make_models(seed=0)
  obs = _with_obstacles(obs, [0.5, 0.8, 1.0, 0.3, 0.6, 0.9, 0.4, 0.7])
  seeing = obstacle_sensitivity(actor, obs, torch.Generator().manual_seed(0))
  assert seeing > 1e-4
  assert action_response(actor, obs, remove_obstacle) > 1e-4
  with torch.no_grad():
    # The encoder no longer reads any obstacle input.
    actor.encoder[0].weight[:, OBSTACLE_POS.start :] = 0.0
  blind = obstacle_sensitivity(actor, obs, torch.Generator().manual_seed(0))
  assert blind == pytest.approx(0.0, abs=1e-7)
  assert action_response(actor, obs, remove_obstacle) == pytest.approx(0.0, abs=1e-7)
  assert action_response(actor, obs, move_ball) > 1e-4
  far = _with_obstacles(obs, [5.0] * NUM_ENVS)
  assert math.isnan(obstacle_sensitivity(actor, far))


def test_the_masked_imitation_term_ignores_how_the_student_answers_an_obstacle():
  obs, student, _ = make_models(seed=0)
  _, teacher, _ = make_models(seed=1)
  near = _with_obstacles(obs, [0.5, 3.0, 1.0, math.inf, 0.2, 2.5, 1.2, math.inf])
  moved = _with_obstacles(obs, [0.9, 0.4, 2.0, math.inf, 1.1, 0.3, 0.6, math.inf])

  def loss(observations: TensorDict) -> torch.Tensor:
    class Batch:
      pass

    Batch.observations = observations
    student(observations, stochastic_output=True)
    term = ImitationTerm(teacher, coef=1.0, student_masked=True)
    return term.compute_loss(student, Batch(), NUM_ENVS)

  with torch.no_grad():
    masked = without_obstacle(near)
    expected = ((student(masked) - teacher(masked)) ** 2).sum(-1).mean()
  assert loss(near).item() == pytest.approx(expected.item(), rel=1e-6)
  # Wherever the obstacle is, the term is the same: no gradient toward ignoring it.
  assert loss(moved).item() == pytest.approx(loss(near).item(), rel=1e-6)


def _observations_73(rows: list[dict]) -> TensorDict:
  """Actor observations with the real layout: 73 proprio values (the command
  last), 11 privileged; ``rows`` give command, ball and obstacle per sample."""
  n = len(rows)
  proprio = torch.randn(n, PROPRIO_DIM, generator=torch.Generator().manual_seed(3))
  privileged = torch.zeros(n, 11)
  for i, row in enumerate(rows):
    proprio[i, BALL_COMMAND] = torch.tensor(row["command"])
    privileged[i, 0:2] = torch.tensor(row["ball"])
    if row.get("obstacle") is not None:
      privileged[i, OBSTACLE_POS] = torch.tensor(row["obstacle"])
      privileged[i, OBSTACLE_PRESENT] = 1.0
  return TensorDict({"actor": proprio, "privileged": privileged}, batch_size=[n])


def test_the_guided_teacher_is_told_the_command_bent_around_the_blocker():
  obs = _observations_73(
    [
      {"command": (0.6, 0.0), "ball": (0.4, 0.0), "obstacle": (1.9, 0.2)},
      {"command": (0.6, 0.0), "ball": (0.4, 0.0), "obstacle": (1.9, 2.0)},
      {"command": (0.6, 0.0), "ball": (0.4, 0.0), "obstacle": None},
      {"command": (0.0, 0.0), "ball": (0.4, 0.0), "obstacle": (1.0, 0.0)},
    ]
  )
  told = with_detour_command(obs, clearance_m=0.9)
  bent = told["actor"][:, BALL_COMMAND]
  # Row 0 blocked: toward (1.9, 0.2 - 0.9) from the ball (0.4, 0), at 0.6 m/s.
  way = torch.tensor([1.5, -0.7])
  assert torch.allclose(bent[0], 0.6 * way / way.norm(), atol=1e-6)
  # Not blocking, absent, or no command: told as it is.
  assert torch.equal(bent[1:], obs["actor"][1:, BALL_COMMAND])
  # Nothing else of the observation changes.
  others = [i for i in range(PROPRIO_DIM) if i not in range(71, 73)]
  assert torch.equal(told["actor"][:, others], obs["actor"][:, others])
  assert torch.equal(told["privileged"], obs["privileged"])


@pytest.mark.slow
def test_the_probe_reads_a_shipped_actor_on_a_real_rollout():
  """`dribble probe`'s measurement end to end: the shipped privileged actor drives
  static scenes on MuJoCo C; its action answers the ball more than the obstacle
  (issue 25 measured 0.41 and 0.092 for it, 0.53 and 0.005 for the blind actor
  shipped until session 13), it answers the blocker moving at all, and the figures come
  from near-obstacle steps of the rollout."""
  from dribblelab.configs import ProbeConfig
  from dribblelab.eval.probe import probe_policy

  result = probe_policy(
    ProbeConfig(
      policy="shipped-privileged",
      condition="static",
      num_envs=8,
      steps=120,
      device="cpu",
      sim="mujoco",
    )
  )
  assert result["near_samples"] > 20
  assert 2.0 < result["action_norm"] < 10.0
  assert result["ball_moved"] > 0.2
  assert 0.03 < result["obstacle_moved"] < result["ball_moved"]
  assert result["obstacle_absent"] > result["obstacle_moved"]


def test_the_detour_near_an_obstacle_holds_while_the_ball_is_beside_it():
  # The ball beside the obstacle (lateral 0.3 m, level with it): the blocked
  # predicate reads false (forward 0), but with near_m the bend still holds.
  ball, target = _rows((1.5, -0.3)), _rows((4.0, -0.3))
  obstacle, present = _rows((1.5, 0.0)), torch.tensor([True])
  cmd = _rows((0.6, 0.0))
  assert torch.equal(detour_velocity(cmd, ball, target, obstacle, present, 0.9), cmd)
  bent = detour_velocity(cmd, ball, target, obstacle, present, 0.9, near_m=0.9)
  assert bent[0, 1] < 0 and math.isclose(bent.norm().item(), 0.6, rel_tol=1e-6)
  # Once past it (0.5 m beyond), the command is the command again.
  past = _rows((2.0, -0.3))
  assert torch.equal(
    detour_velocity(cmd, past, target, obstacle, present, 0.9, 0.9), cmd
  )


def test_the_dagger_warmup_regresses_on_the_teacher_then_hands_over_to_ppo():
  from test_phase1 import fill_and_update, make_alg

  from dribblelab.train.dagger import DaggerPPO

  obs, actor, critic = make_models(seed=0)
  _, teacher, _ = make_models(seed=1)
  alg = make_alg(
    DaggerPPO, actor, critic, obs, imitation_coef=1.0, imitation_warmup_iterations=2
  )
  alg.set_teacher(teacher)
  ppo_rate = alg.learning_rate
  first = fill_and_update(alg, seed=1)
  second = fill_and_update(alg, seed=1)
  # Supervised updates: no surrogate, and the same states fit the teacher better.
  assert first["surrogate"] == 0.0 and second["surrogate"] == 0.0
  assert second["imitation"] < first["imitation"]
  assert alg.optimizer.param_groups[0]["lr"] == alg.imitation_warmup_lr
  assert alg.learning_rate == alg.imitation_warmup_lr  # what the runner logs
  third = fill_and_update(alg, seed=1)
  assert third["surrogate"] != 0.0 and alg.iteration == 3
  # PPO took over at its own step size (which its adaptive schedule may move once).
  assert alg.learning_rate == pytest.approx(ppo_rate) or alg.learning_rate in (
    pytest.approx(ppo_rate * 1.5),
    pytest.approx(ppo_rate / 1.5),
  )


def test_the_wide_variant_doubles_firms_costs_and_widens_the_robots_ramp():
  firm, wide = _stage2_under("firm"), _stage2_under("wide")
  _assert_costs_scaled(firm, wide, 2)
  robot = wide.rewards["robot_obstacle_proximity"].params
  assert robot["outer"] - robot["inner"] == pytest.approx(0.8)
  ball = wide.rewards["ball_obstacle_proximity"].params
  assert ball == firm.rewards["ball_obstacle_proximity"].params


def test_the_steer_variant_is_firm_with_the_heading_cost():
  firm, steer = _stage2_under("firm"), _stage2_under("steer")
  assert "ball_toward_obstacle" not in firm.rewards
  heading = steer.rewards.pop("ball_toward_obstacle")
  assert heading.func is ball_toward_obstacle and heading.weight < 0
  _assert_same_rewards(steer, firm)


def test_the_halt_variant_is_firm_with_an_end_on_touching_a_static_blocker():
  firm, halt = _stage2_under("firm"), _stage2_under("halt")
  assert "blocker_contact" not in firm.terminations
  end = halt.terminations.pop("blocker_contact")
  assert end.func is robot_touched_blocker and not end.time_out
  assert end.params == {"sensor_name": "robot_obstacle_contact"}
  # Nothing else differs: the same reward table and the same other ends.
  assert halt.terminations.keys() == firm.terminations.keys()
  _assert_same_rewards(halt, firm)


def _bending_actor(obs: TensorDict, bend: tuple[float, float] = (0.0, 0.0)):
  torch.manual_seed(0)
  groups = {"actor": ["actor", "privileged"], "critic": ["critic"]}
  return PrivilegedEncoderModel(
    obs,
    groups,
    "actor",
    4,
    hidden_dims=(32,),
    command_bend_m=bend[0],
    command_bend_near_m=bend[1],
  )


def test_a_bending_actor_reads_the_command_bent_and_its_checkpoint_carries_it():
  """The ``bent`` variant's actor: its MLP reads the command bent around the
  obstacle it is given (a blocked row bends, the others do not), its checkpoint
  carries the bend to a loader that builds the paper's actor, and a checkpoint
  from before the bend loads and passes the loaders' size check."""
  obs = _observations_73(
    [
      {"command": (0.6, 0.0), "ball": (0.4, 0.0), "obstacle": (1.9, 0.2)},
      {"command": (0.6, 0.0), "ball": (0.4, 0.0), "obstacle": None},
    ]
  )
  obs["critic"] = torch.zeros(2, 5)
  plain, bending = _bending_actor(obs), _bending_actor(obs, (0.9, 0.9))
  # A checkpoint from before the bend: the weights, and no bend key. Strict loading
  # takes it, and the actor keeps the bend it was built with.
  old = {k: v for k, v in plain.state_dict().items() if "command_bend" not in k}
  assert len(old) == len(plain.state_dict()) - 1
  bending.load_state_dict(old)
  assert bending.command_bend == (0.9, 0.9) and plain.command_bend == (0.0, 0.0)
  told = with_detour_command(obs, 0.9, 0.9)
  with torch.no_grad():
    torch.testing.assert_close(bending(obs), plain(told))
    assert not torch.allclose(bending(obs)[0], plain(obs)[0])
    torch.testing.assert_close(bending(obs)[1], plain(obs)[1])
  # A loader builds the paper's actor and gets the bend from the checkpoint.
  loaded = _bending_actor(obs)
  loaded.load_state_dict(bending.state_dict())
  assert loaded.command_bend == (0.9, 0.9)
  check_matches({"actor_state_dict": old}, loaded, Path("old.pt"), "checkpoint")


def test_a_stage_keeps_its_own_bend_and_its_teacher_never_bends(tmp_path):
  """`start_from` a checkpoint of another bend keeps the stage's (its variant's);
  the teacher reads the command it is told, so it is built without a bend."""
  from test_phase1 import fake_obs, make_alg

  obs = fake_obs(torch.Generator().manual_seed(0))
  obs["actor"] = _observations_73([{"command": (0.6, 0.0), "ball": (0.4, 0.0)}] * 8)[
    "actor"
  ]
  student, other = _bending_actor(obs, (0.9, 0.9)), _bending_actor(obs, (0.5, 0.2))
  _, _, critic = make_models()
  critic = type(critic)(obs, {"critic": ["critic"]}, "critic", 1, hidden_dims=(32,))
  alg = make_alg(DaggerPPO, student, critic, obs, imitation_coef=0.3)
  data = {
    "actor_state_dict": other.state_dict(),
    "critic_state_dict": critic.state_dict(),
  }
  alg.start_from(data, tmp_path / "init.pt", "--init checkpoint")
  assert alg.get_policy().command_bend == (0.9, 0.9)
  for key, value in other.state_dict().items():
    if "command_bend" not in key:
      assert torch.equal(alg.get_policy().state_dict()[key], value)
  alg.teacher_from(data, tmp_path / "teacher.pt", "--teacher checkpoint")
  assert alg.teacher.command_bend == (0.0, 0.0)


def test_the_bent_variant_is_firm_with_the_actor_bending_as_the_teacher_is_told(
  tmp_path,
):
  firm, bent = AVOIDANCE_VARIANTS["firm"], AVOIDANCE_VARIANTS["bent"]
  assert bent == replace(firm, actor_bends_command=True)
  for name, want in (("firm", (0.0, 0.0)), ("bent", (0.9, 0.9))):
    cfg = _stage2_runner_cfg(tmp_path, name)
    actor = (cfg["actor"]["command_bend_m"], cfg["actor"]["command_bend_near_m"])
    assert actor == want
    # The teacher is told the same bend the student reads.
    assert cfg["algorithm"]["imitation_detour_m"] == firm.detour_clearance_m == 0.9
    assert cfg["algorithm"]["imitation_detour_near_m"] == firm.detour_near_m


def test_the_robot_faces_a_waypoint_beside_a_blocker_on_its_way_to_the_ball():
  env = _proximity_env(
    robot_xy=[[0.0, 0.0]] * 4,
    ball_xy=[[1.0, 0.0]] * 4,
    # On the way, 0.1 m to the left; 0.9 m to the side; absent; beyond the ball.
    obstacle_xy=[[0.5, 0.1], [0.5, 0.9], [0.5, 0.0], [1.5, 0.0]],
    present=[True, True, False, True],
  )
  std = 0.6
  yaw = robot_ball_yaw(env, std, detour_clearance=0.8)
  # Row 0: pass on the right, facing (0.5, 0.1 - 0.8) rather than the ball.
  error = math.atan2(-0.7, 0.5)
  assert yaw[0].item() == pytest.approx(math.exp(-(error**2) / std**2), rel=1e-6)
  # The others face the ball, as the paper's term pays everywhere.
  assert torch.allclose(yaw[1:], torch.ones(3))
  assert torch.allclose(robot_ball_yaw(env, std), torch.ones(4))


def test_the_imitation_term_can_skip_samples_whose_way_to_the_ball_is_blocked():
  obs, student, _ = make_models(seed=0)
  _, teacher, _ = make_models(seed=1)
  obs = obs.clone()
  privileged = obs["privileged"]
  privileged[:, BALL_POS] = torch.tensor([1.0, 0.0, 0.0])
  # Blocking; to the side; absent; behind the robot; beyond the ball; the rest
  # blocking (0.3 m to the right of the way).
  obstacles = [(0.5, 0.1), (0.5, 0.9), (0.5, 0.0), (-0.5, 0.0), (1.5, 0.0)]
  obstacles += [(0.6, -0.3)] * (NUM_ENVS - len(obstacles))
  privileged[:, OBSTACLE_POS] = torch.tensor(obstacles)
  privileged[:, OBSTACLE_PRESENT] = 1.0
  privileged[2, OBSTACLE_PRESENT] = 0.0
  term = ImitationTerm(teacher, coef=1.0, gate_robot_way=True)
  kept = term.sample_weight(privileged)
  assert kept.tolist() == [0.0, 1.0, 1.0, 1.0, 1.0] + [0.0] * (NUM_ENVS - 5)
  assert ImitationTerm(teacher, coef=1.0).sample_weight(privileged) is None

  class Batch:
    observations = obs

  student(obs, stochastic_output=True)
  loss = term.compute_loss(student, Batch(), NUM_ENVS)
  with torch.no_grad():
    error = ((student(obs) - teacher(without_obstacle(obs))) ** 2).sum(-1)
  assert loss.item() == pytest.approx(error[kept > 0].mean().item(), rel=1e-6)


def test_the_around_variant_is_firm_with_the_robots_own_way_round(tmp_path):
  firm, around = AVOIDANCE_VARIANTS["firm"], AVOIDANCE_VARIANTS["around"]
  assert around == replace(
    firm, robot_detour_clearance_m=0.8, imitation_gate_robot_way=True
  )
  bent = AVOIDANCE_VARIANTS["bent"]
  assert AVOIDANCE_VARIANTS["bent-around"] == replace(
    bent, robot_detour_clearance_m=0.8, imitation_gate_robot_way=True
  )
  firm_cfg, around_cfg = _stage2_under("firm"), _stage2_under("around")
  yaw = around_cfg.rewards["robot_ball_yaw"]
  assert yaw.params.pop("detour_clearance") == pytest.approx(0.8)
  _assert_same_rewards(around_cfg, firm_cfg)
  for name, gated in (("firm", False), ("around", True)):
    cfg = _stage2_runner_cfg(tmp_path, name)
    assert cfg["algorithm"]["imitation_gate_robot_way"] is gated


def test_the_around_strong_variant_is_around_with_the_way_round_term():
  around, strong = _stage2_under("around"), _stage2_under("around-strong")
  term = strong.rewards.pop("robot_way_round")
  assert term.func is robot_way_round and term.weight == 10.0
  assert term.params == {"clearance": pytest.approx(0.8), "std": 0.6}
  _assert_same_rewards(strong, around)
