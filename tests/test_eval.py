"""The evaluation protocol end to end: records, resume, bad input, reports."""

from __future__ import annotations

import json
import math
import shutil
from contextlib import contextmanager

import pytest
import torch

from dribblelab.checkpoints import DribbleError, final_checkpoint
from dribblelab.cli import main
from dribblelab.configs import EvalConfig
from dribblelab.eval.protocol import evaluate, trajectory_trials
from dribblelab.eval.records import read_records
from dribblelab.report.metrics import summarize

pytestmark = pytest.mark.slow


def run_eval(out, **kwargs):
  cfg = dict(out=out, seeds=1, trials=2, device="cpu", num_envs=4)
  cfg.update(kwargs)
  return evaluate(EvalConfig(**cfg))


def test_random_policy_eval_writes_every_file(tmp_path, capsys):
  out = tmp_path / "eval"
  argv = [
    "eval",
    "--policy",
    "random",
    "--out",
    str(out),
    "--seeds",
    "1",
    "--trials",
    "2",
  ]
  assert main(argv + ["--device", "cpu"]) == 0
  # Quiet by default: mjlab's manager tables (one set per condition's env) go to
  # the folder's env.log, not to the console.
  assert "Active Reward Terms" not in capsys.readouterr().out
  assert (out / "env.log").read_text().count("Active Reward Terms") == 3
  records = read_records(out / "trials.jsonl")
  assert len(records) == 6
  assert {r["condition"] for r in records} == {"no_obstacle", "static", "attacker"}
  for r in records:
    assert r["outcome"] in {"success", "fall", "ball_lost", "timeout"}
    assert r["episode_time_s"] > 0
    assert (r["min_ball_obstacle_clearance_m"] is None) == (
      r["condition"] == "no_obstacle"
    )
    assert r["perception"]["n_steps"] == round(r["episode_time_s"] / 0.02)
  protocol = json.loads((out / "protocol.json").read_text())
  # The paper's protocol by default.
  assert protocol["policy"] == "random" and protocol["out_of_view"] == "ground-truth"
  for name in (
    "summary.json",
    "table1_main.md",
    "table1_main.tex",
    "table1_main.csv",
    "table2_velocity.md",
    "table3_perception.csv",
    "outcomes.png",
    "trajectories.png",
  ):
    assert (out / name).is_file(), name
  assert len(list((out / "trajectories").glob("*.npz"))) == 6


def test_interrupted_evaluation_resumes_to_the_same_summary(tmp_path):
  full = run_eval(tmp_path / "full", policy="zero", conditions=("static",), trials=3)
  expected = summarize(read_records(full / "trials.jsonl"))
  cut = tmp_path / "cut"
  shutil.copytree(full, cut)
  lines = (cut / "trials.jsonl").read_text().splitlines()
  # Killed while writing the third record: two whole lines and a torn one.
  (cut / "trials.jsonl").write_text("\n".join(lines[:2]) + "\n" + lines[2][:40])
  run_eval(cut, policy="zero", conditions=("static",), trials=3)
  resumed = read_records(cut / "trials.jsonl")
  assert len(resumed) == 3
  got = summarize(resumed)
  for key in ("SR", "FR", "LR", "T2T_C", "RCR", "MBC", "c_fov"):
    assert got[key] == pytest.approx(expected[key], rel=1e-4, abs=1e-6), key


def _by_trial(records):
  return {(r["seed"], r["trial"]): (r["outcome"], r["episode_time_s"]) for r in records}


def test_an_interrupted_random_baseline_resumes_to_the_same_records(tmp_path):
  """The random policy's noise is seeded per trial: which env runs a trial, and
  what ran there before, change nothing."""
  full = run_eval(tmp_path / "full", policy="random", conditions=("static",), trials=4)
  expected = _by_trial(read_records(full / "trials.jsonl"))
  cut = tmp_path / "cut"
  shutil.copytree(full, cut)
  lines = (cut / "trials.jsonl").read_text().splitlines()
  (cut / "trials.jsonl").write_text(lines[0] + "\n")  # killed after one trial
  run_eval(cut, policy="random", conditions=("static",), trials=4)
  assert _by_trial(read_records(cut / "trials.jsonl")) == expected


def test_first_seed_draws_fresh_scenes(tmp_path):
  out = run_eval(
    tmp_path / "held_out",
    policy="zero",
    conditions=("no_obstacle",),
    first_seed=7,
    seeds=2,
    trials=1,
  )
  assert set(_by_trial(read_records(out / "trials.jsonl"))) == {(7, 0), (8, 0)}
  assert json.loads((out / "protocol.json").read_text())["first_seed"] == 7
  # Trajectories are the first trials in seed order, across seeds: three asked
  # for (the default) and one trial per seed run, so seed 7's and seed 8's.
  kept = sorted(p.name for p in (out / "trajectories").glob("*.npz"))
  assert kept == ["no_obstacle_s7_t0.npz", "no_obstacle_s8_t0.npz"]


def test_bad_input_fails_clearly_and_keeps_records(tmp_path):
  out = run_eval(
    tmp_path / "eval", policy="zero", conditions=("no_obstacle",), trials=1
  )
  before = (out / "trials.jsonl").read_bytes()
  with pytest.raises(DribbleError, match="policy='zero', not 'random'"):
    run_eval(out, policy="random", conditions=("no_obstacle",), trials=1)
  with pytest.raises(DribbleError, match="unknown condition"):
    run_eval(out, policy="zero", conditions=("mud",))
  with pytest.raises(DribbleError, match="--trials must be positive"):
    run_eval(out, policy="zero", trials=0)
  with pytest.raises(DribbleError, match="--first-seed must be >= 0"):
    run_eval(out, policy="zero", first_seed=-1)
  with pytest.raises(DribbleError, match="does not exist"):
    run_eval(out, checkpoint=tmp_path / "missing.pt")
  with pytest.raises(DribbleError, match="--oracle ball_spin: choose from ball_pos"):
    run_eval(out, policy="zero", oracle=("ball_spin",))
  with pytest.raises(DribbleError, match="this policy is zero: drop --oracle"):
    run_eval(out, policy="zero", oracle=("ball_vel",))
  with pytest.raises(DribbleError, match="'none' means no true term"):
    run_eval(out, policy="zero", oracle=("none", "ball_vel"))
  with pytest.raises(DribbleError, match="has no actor: drop --command-bend"):
    run_eval(out, policy="zero", command_bend=0.9)
  assert (out / "trials.jsonl").read_bytes() == before
  assert main(["eval", "--policy", "zero", "--seeds", "0", "--out", str(out)]) == 2
  bend = ["eval", "--policy", "zero", "--command-bend", "-1", "--out", str(out)]
  assert main(bend) == 2
  assert (out / "trials.jsonl").read_bytes() == before


def test_privileged_and_deployable_checkpoints_evaluate(distilled_run, tmp_path):
  priv = run_eval(
    tmp_path / "priv",
    checkpoint=final_checkpoint(distilled_run, 3),
    conditions=("attacker",),
    trials=1,
  )
  assert json.loads((priv / "protocol.json").read_text())["policy"] == "privileged"
  record = read_records(priv / "trials.jsonl")[0]
  assert record["perception"]["n_estimated"] == 0  # ground truth: no estimates
  deploy = run_eval(
    tmp_path / "deploy",
    checkpoint=distilled_run / "phase2" / "final.pt",
    conditions=("static",),
    trials=1,
    out_of_view="ground-truth",
  )
  protocol = json.loads((deploy / "protocol.json").read_text())
  assert (
    protocol["policy"] == "deployable" and protocol["out_of_view"] == "ground-truth"
  )
  p = read_records(deploy / "trials.jsonl")[0]["perception"]
  assert p["n_estimated"] == p["n_in_view"]


def test_deployable_head_ignores_a_ball_it_cannot_see():
  from scenes import reset_with, scene

  from dribblelab.eval.policies import DeployableEvalPolicy
  from dribblelab.eval.rollout import build_eval_env
  from dribblelab.policy.build import build_actor
  from dribblelab.policy.visual import VisualAdaptationModule
  from dribblelab.tasks.dribble.mdp import metrics

  env = build_eval_env("no_obstacle", 2, "cpu", vision=True, sim="mujoco")
  try:
    env.reset()
    # The robot faces +x; the two balls lie behind it, on either side.
    obs = reset_with(env, [scene(ball_xy=(-1.0, 0.4)), scene(ball_xy=(-1.3, -0.7))])
    torch.manual_seed(0)
    head = env.action_manager.get_term("head")
    actor = build_actor(obs, env.action_manager.total_action_dim)
    policy = DeployableEvalPolicy(VisualAdaptationModule(), actor, head, "none")
    targets = []
    for _ in range(15):
      in_view = metrics.ball_in_view(env) > 0
      assert not in_view.any()
      obs, *_ = env.step(policy.act(obs, in_view))
      targets.append(head.target.clone())
  finally:
    env.close()
  targets = torch.stack(targets)  # [T, 2 envs, (yaw, pitch)]
  # Same image, same head angles, same estimate: the head moves alike in both
  # envs, wherever the unseen ball is.
  torch.testing.assert_close(targets[:, 0], targets[:, 1], atol=1e-4, rtol=0)
  assert (targets[-1] - targets[0]).abs().max() > 0.1  # and it does move


@contextmanager
def _two_static_scenes():
  """Two static scenes in a depth env, with a fresh actor and visual module:
  (obs, head term, actor, visual)."""
  from scenes import reset_with, scene

  from dribblelab.eval.rollout import build_eval_env
  from dribblelab.policy.build import build_actor
  from dribblelab.policy.visual import VisualAdaptationModule

  env = build_eval_env("static", 2, "cpu", vision=True, sim="mujoco")
  try:
    env.reset()
    obs = reset_with(
      env,
      [
        scene(ball_xy=(0.6, 0.0), obstacle_xy=(1.5, 0.3), obstacle_mode=1),
        scene(ball_xy=(0.8, 0.2), obstacle_xy=(2.0, -0.5), obstacle_mode=1),
      ],
    )
    torch.manual_seed(0)
    head = env.action_manager.get_term("head")
    actor = build_actor(obs, env.action_manager.total_action_dim)
    yield obs, head, actor, VisualAdaptationModule()
  finally:
    env.close()


def test_oracle_gives_the_deployable_policy_the_true_terms():
  """``--oracle``: the named terms of the module's estimate are the truth, and the
  phase-1 encoder maps the estimate to the latent; all of them true give the
  privileged policy's action."""
  from dribblelab.eval.policies import DeployableEvalPolicy
  from dribblelab.policy.visual import privileged_estimate
  from dribblelab.spec import BALL_VEL, PRIVILEGED_LAYOUT
  from dribblelab.tasks.dribble.env_cfg import HEAD_GROUP

  with _two_static_scenes() as (obs, head, actor, visual):
    in_view = torch.ones(2, dtype=torch.bool)

    def act(oracle):
      return DeployableEvalPolicy(visual, actor, head, "ground-truth", oracle).act(
        obs, in_view
      )

    truth = obs["privileged"]
    with torch.no_grad():
      everything = act(tuple(PRIVILEGED_LAYOUT))
      privileged = actor.action_mean(obs["actor"], actor.encode(truth))
      out = visual.step(obs["depth"], obs[HEAD_GROUP], visual.initial_hidden(2, "cpu"))
      estimate = privileged_estimate(out)
      estimate[:, BALL_VEL] = truth[:, BALL_VEL]
      true_velocity = actor.action_mean(obs["actor"], actor.encode(estimate))
      control = actor.action_mean(obs["actor"], actor.encode(privileged_estimate(out)))
      torch.testing.assert_close(everything, privileged)
      torch.testing.assert_close(act(("ball_vel",)), true_velocity)
      assert not torch.allclose(act(("ball_vel",)), act(()))
      # The control: nothing true, the encoder's latent on the module's estimate.
      torch.testing.assert_close(act(("none",)), control)
      assert not torch.allclose(act(("none",)), act(()))


def test_encoder_latent_source_acts_on_the_encoder_of_the_modules_estimate():
  """Latent source ``encoder``: the actor acts on the phase-1 encoder's latent of
  the module's own estimate (the ``--oracle none`` control, now a policy), and under
  the paper's protocol on that estimate with the true ball where it is out of view."""
  from dribblelab.eval.policies import DeployableEvalPolicy
  from dribblelab.policy.visual import privileged_estimate
  from dribblelab.spec import BALL_POS
  from dribblelab.tasks.dribble.env_cfg import HEAD_GROUP

  with _two_static_scenes() as (obs, head, actor, visual):
    # The first env's ball counts as out of view: the paper's protocol swaps in
    # the true ball there, and only there.
    in_view = torch.tensor([False, True])

    def act(out_of_view, source, oracle=()):
      policy = DeployableEvalPolicy(
        visual, actor, head, out_of_view, oracle, latent_source=source
      )
      return policy.act(obs, in_view)

    with torch.no_grad():
      out = visual.step(obs["depth"], obs[HEAD_GROUP], visual.initial_hidden(2, "cpu"))
      estimate = privileged_estimate(out)
      expected = actor.action_mean(obs["actor"], actor.encode(estimate))
      torch.testing.assert_close(act("none", "encoder"), expected)
      torch.testing.assert_close(
        act("none", "encoder"), act("none", "module", ("none",))
      )
      assert not torch.allclose(act("none", "encoder"), act("none", "module"))
      estimate[0, BALL_POS] = obs["privileged"][0, BALL_POS]
      expected = actor.action_mean(obs["actor"], actor.encode(estimate))
      torch.testing.assert_close(act("ground-truth", "encoder"), expected)


def test_the_command_bend_tells_the_actor_the_command_bent_around_its_belief():
  """A bending actor (the ``bent`` variant, ``--command-bend``): a privileged
  policy's is told the command bent around the true blocker; a deployable one's
  around the obstacle of the estimate it acts on, so a blocker its module does not
  see bends nothing, and one made true by ``--oracle`` bends as the truth does."""
  from dribblelab.eval.policies import DeployableEvalPolicy, PrivilegedPolicy
  from dribblelab.policy.command_bend import bent_proprio
  from dribblelab.policy.visual import privileged_estimate
  from dribblelab.spec import BALL_COMMAND, PRIVILEGED_LAYOUT
  from dribblelab.tasks.dribble.env_cfg import HEAD_GROUP

  with _two_static_scenes() as (obs, head, actor, visual):
    in_view = torch.ones(2, dtype=torch.bool)
    truth = obs["privileged"]
    proprio = obs["actor"].clone()
    told = bent_proprio(proprio, truth, 0.9, 0.9)
    # The first scene's blocker stands 0.9 m ahead of its ball, on the way.
    assert not torch.allclose(told[0, BALL_COMMAND], proprio[0, BALL_COMMAND])

    def deployable(oracle):
      policy = DeployableEvalPolicy(visual, actor, head, "none", oracle, "encoder")
      return policy.act(obs, in_view)

    with torch.no_grad():
      straight = actor(obs)
      assert actor.command_bend == (0.0, 0.0)  # as built: the paper's command
      actor.set_command_bend(0.9, 0.9)
      bent = PrivilegedPolicy(actor).act(obs, in_view)
      torch.testing.assert_close(bent, actor.action_mean(told, actor.encode(truth)))
      assert not torch.allclose(bent[0], straight[0])
      assert torch.equal(obs["actor"], proprio)  # the caller's observation is kept
      torch.testing.assert_close(
        deployable(tuple(PRIVILEGED_LAYOUT)), bent, atol=1e-5, rtol=0
      )
      out = visual.step(obs["depth"], obs[HEAD_GROUP], visual.initial_hidden(2, "cpu"))
      estimate = privileged_estimate(out)
      assert (estimate[:, -1] == 0).all()  # this untrained module sees no obstacle
      unbent = actor.action_mean(proprio, actor.encode(estimate))
      torch.testing.assert_close(deployable(("none",)), unbent)


def test_the_simulated_head_aims_above_the_estimate_by_the_policys_offset():
  from dribblelab.eval.rollout import build_eval_env

  env = build_eval_env("no_obstacle", 2, "cpu", vision=True, sim="mujoco")
  try:
    env.reset()
    head = env.action_manager.get_term("head")
    ball = torch.tensor([[0.5, 0.0, -0.4], [0.8, 0.3, -0.4]])
    targets = []
    for offset in (0.0, 0.15):
      head.reset()
      head.set_aim_pitch_offset(offset)
      head.set_ball_estimate(ball, torch.ones(2, dtype=torch.bool))
      for _ in range(60):  # past the rate limit, the sim not stepped
        head.process_actions(torch.zeros(2, 0))
      targets.append(head.target.clone())
  finally:
    env.close()
  torch.testing.assert_close(targets[1][:, 0], targets[0][:, 0])
  torch.testing.assert_close(targets[1][:, 1], targets[0][:, 1] - 0.15)


def test_a_checkpoint_gives_its_head_aim_offset_in_radians():
  from dribblelab.policy.build import head_aim_offset_of

  def checkpoint(config):
    return {"infos": {"dribblelab": {"phase": 2, "config": config}}}

  assert head_aim_offset_of(checkpoint({"seed": 42})) == 0.0
  offset = head_aim_offset_of(checkpoint({"head_aim_offset_deg": 12.0}))
  assert offset == pytest.approx(math.radians(12.0))


def test_a_checkpoint_names_its_latent_source_or_reads_as_the_papers(tmp_path):
  from dribblelab.errors import DribbleError
  from dribblelab.policy.build import latent_source_of

  def checkpoint(config):
    return {"infos": {"dribblelab": {"phase": 2, "config": config}}}

  path = tmp_path / "final.pt"
  assert latent_source_of(checkpoint({"seed": 42}), path) == "module"
  assert latent_source_of(checkpoint({"latent_source": "encoder"}), path) == "encoder"
  with pytest.raises(DribbleError, match="latent source 'truth'"):
    latent_source_of(checkpoint({"latent_source": "truth"}), path)


def test_ablation_writes_table4(smoke_run, tmp_path):
  # A copy: RUN/ablation would otherwise land in the session's smoke run.
  run = tmp_path / "run"
  shutil.copytree(smoke_run, run)
  argv = ["ablate", "--run-dir", str(run), "--seeds", "1", "--trials", "1"]
  assert main(argv + ["--device", "cpu"]) == 0
  table = (run / "ablation" / "table4_curriculum.md").read_text()
  assert "Stage 1" in table and "Stage 3" in table and "paper" in table
  assert (run / "ablation" / "ablation_heatmap.png").is_file()


def test_trajectories_beyond_one_seeds_trials_come_from_the_next_seeds():
  cfg = EvalConfig(first_seed=100, seeds=3, trials=4, trajectories=6)
  assert trajectory_trials(cfg) == {
    (100, 0),
    (100, 1),
    (100, 2),
    (100, 3),
    (101, 0),
    (101, 1),
  }
  # More than the condition has: every trial, none past the last seed.
  every = trajectory_trials(
    EvalConfig(first_seed=100, seeds=3, trials=4, trajectories=50)
  )
  assert len(every) == 12 and max(seed for seed, _ in every) == 102
  assert trajectory_trials(EvalConfig(trajectories=0)) == set()
