"""The dribbling world: robot model, ball, obstacle, MDP terms, stages, tasks."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest
import torch
from scenes import reset_with, scene

from dribblelab.robots import t1
from dribblelab.scene import BALL_RADIUS, OBSTACLE_PARK_XY
from dribblelab.scene.ball import build_ball_spec
from dribblelab.spec import BALL_COMMAND, CONTROL_DT_S, PRIVILEGED_DIM, PROPRIO_DIM
from dribblelab.tasks.dribble import stages
from dribblelab.tasks.dribble.mdp import geometry, metrics, rewards, terminations
from dribblelab.tasks.dribble.mdp.scene_sampler import sample_scenes, trial_scene

TASK_IDS = [stages.stage_task_id(s) for s in stages.STAGES] + [
  stages.WALK_TASK_ID,
  stages.DEPTH_TASK_ID,
  stages.ROBUST_TASK_ID,
  *stages.CONDITION_TASK_IDS.values(),
]

# The paper's reward table, typed in from the paper independently of env_cfg.py.
PAPER_REWARD_WEIGHTS = {
  "ball_velocity_tracking": 3.0,
  "ball_speed_tracking": 2.0,
  "ball_heading_tracking": 2.0,
  "robot_ball_distance": 0.05,
  "robot_ball_yaw": 2.0,
  "ball_target_progress": 2.0,
  "swing_phase": 3.0,
  "stance_phase": 2.0,
  "pose_arms": 1.0,
  "pose_legs": 1.0,
  "feet_distance": -6.0,
  "foot_foot_contact": -5.0,
  "nonfoot_ball_contact": -2.0,
  "ball_target_reached": 50.0,
  "robot_obstacle_collision": -10.0,
  "ball_obstacle_collision": -10.0,
  "foot_slip": -0.1,
  "upright": 1.0,
  "body_angular_velocity": -0.05,
  "angular_momentum": -0.5,
  "dof_pos_limits": -1.0,
  "action_rate_l2": -0.1,
  "foot_swing_height": -0.25,
  "soft_landing": -1e-5,
  "self_collisions": -1.0,
}


def zero_step(env):
  return env.step(torch.zeros(env.num_envs, env.action_manager.total_action_dim))


def test_robot_model_matches_reference_figures():
  model = t1.build_t1_spec().compile()
  assert model.njnt == 24  # free joint + 23 hinges
  assert len(t1.BODY_JOINTS) == 21 and not set(t1.HEAD_JOINTS) & set(t1.BODY_JOINTS)
  assert sum(model.body_mass) == pytest.approx(31.6, abs=0.05)
  knee = model.joint("Left_Knee_Pitch")
  assert tuple(knee.range) == pytest.approx((0.0, 2.34))
  gains = t1.joint_gains()
  assert gains["Left_Knee_Pitch"][0] == pytest.approx(60.0 / 0.25)
  assert gains["Left_Ankle_Roll"][0] == pytest.approx(15.0 / 0.25)
  # Critical damping: kd^2 = 4 kp I.
  inertia = t1.effective_joint_inertia()["Left_Hip_Pitch"]
  kp, kd, _ = gains["Left_Hip_Pitch"]
  assert kd**2 == pytest.approx(4 * kp * inertia)


def test_ball_rolls_and_slows_like_on_grass():
  spec = build_ball_spec()
  spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=(10, 10, 0.1))
  model = spec.compile()
  data = mujoco.MjData(model)
  data.qpos[2] = BALL_RADIUS
  data.qvel[0] = 2.0
  data.qvel[4] = 2.0 / BALL_RADIUS  # rolling without slipping about +y
  mujoco.mj_forward(model, data)
  steps = int(1.0 / model.opt.timestep)
  for _ in range(steps):
    mujoco.mj_step(model, data)
  deceleration = 2.0 - data.qvel[0]
  assert 0.35 < deceleration < 0.75, deceleration
  assert data.qpos[2] == pytest.approx(BALL_RADIUS, abs=2e-3)


def test_static_blocker_lies_on_the_corridor():
  params = stages.CONDITIONS["static"]
  s = sample_scenes(params, 200, torch.Generator().manual_seed(0))
  segment = s.target_xy - s.ball_xy
  length = segment.norm(dim=-1)
  rel = s.obstacle_xy - s.ball_xy
  forward = (rel * segment).sum(-1) / length
  lateral = (segment[:, 0] * rel[:, 1] - segment[:, 1] * rel[:, 0]).abs() / length
  assert (forward > 0).all() and (forward < length).all()
  assert (lateral <= 0.3 + 1e-5).all()
  assert (s.obstacle_mode == 1).all()


def test_trial_scenes_depend_on_condition_seed_and_trial_only():
  params = stages.CONDITIONS["attacker"]
  a = trial_scene(params, "attacker", 0, 3)
  b = trial_scene(params, "attacker", 0, 3)
  c = trial_scene(params, "attacker", 0, 4)
  d = trial_scene(params, "attacker", 1, 3)
  assert torch.equal(a.target_xy, b.target_xy) and torch.equal(
    a.obstacle_xy, b.obstacle_xy
  )
  assert not torch.equal(a.target_xy, c.target_xy)
  assert not torch.equal(a.target_xy, d.target_xy)
  assert 0.1 <= a.attacker_speed.item() <= 0.4


# Trial scenes as drawn before the depth task's obstacle mix existed: (condition,
# seed, trial) -> robot yaw, ball xy, target xy, obstacle xy, attacker speed, ball
# speed command. Every evaluation must keep meeting exactly these scenes.
PINNED_TRIALS = {
  ("no_obstacle", 0, 0): (
    0.22758,
    0.507,
    0.25698,
    3.08477,
    3.76031,
    0.0,
    60.0,
    0.0,
    0.72068,
  ),
  ("no_obstacle", 4, 9): (
    1.30886,
    0.06756,
    0.38501,
    -2.23791,
    2.60324,
    0.0,
    60.0,
    0.0,
    0.54422,
  ),
  ("static", 0, 0): (
    -0.51832,
    0.29846,
    -0.275,
    1.64793,
    -3.59174,
    0.82185,
    -2.1476,
    0.0,
    0.51452,
  ),
  ("static", 4, 9): (
    -1.93107,
    -0.21965,
    -0.54349,
    -3.60362,
    -3.25638,
    -1.81636,
    -1.96111,
    0.0,
    0.58656,
  ),
  ("attacker", 0, 0): (
    1.87549,
    -0.03,
    0.4204,
    1.57718,
    4.08234,
    1.7906,
    2.38736,
    0.14044,
    0.54327,
  ),
  ("attacker", 4, 9): (
    2.52493,
    -0.40943,
    0.42919,
    0.29722,
    3.69342,
    -0.95031,
    3.02421,
    0.12235,
    0.58939,
  ),
}


@pytest.mark.parametrize("key", list(PINNED_TRIALS))
def test_trial_scenes_are_pinned(key):
  condition, seed, trial = key
  s = trial_scene(stages.CONDITIONS[condition], condition, seed, trial)
  got = torch.cat(
    [
      s.robot_yaw,
      s.ball_xy[0],
      s.target_xy[0],
      s.obstacle_xy[0],
      s.attacker_speed,
      s.ball_speed_command,
    ]
  )
  torch.testing.assert_close(got, torch.tensor(PINNED_TRIALS[key]), atol=1e-5, rtol=0)
  assert (
    s.obstacle_mode.item()
    == stages.OBSTACLE_MODE_IDS[stages.CONDITIONS[condition].obstacle_mode]
  )


def test_depth_scenes_mix_the_three_obstacle_modes():
  s = sample_scenes(stages.DEPTH_SCENE, 3000, torch.Generator().manual_seed(0))
  shares = torch.bincount(s.obstacle_mode, minlength=3) / 3000
  torch.testing.assert_close(shares, torch.full((3,), 1 / 3), atol=0.03, rtol=0)
  absent, attacker = s.obstacle_mode == 0, s.obstacle_mode == 2
  parked = torch.tensor(OBSTACLE_PARK_XY)
  assert (s.obstacle_xy[absent] == parked).all()
  assert (s.attacker_speed[~attacker] == 0).all()
  assert (
    (s.attacker_speed[attacker] >= 0.1) & (s.attacker_speed[attacker] <= 0.4)
  ).all()
  # Blockers sit on the corridor, as in the static condition.
  blocker = s.obstacle_mode == 1
  segment = (s.target_xy - s.ball_xy)[blocker]
  rel = (s.obstacle_xy - s.ball_xy)[blocker]
  forward = (rel * segment).sum(-1) / segment.norm(dim=-1)
  assert (forward > 0).all() and (forward < segment.norm(dim=-1)).all()


def test_an_obstacle_mix_must_be_probabilities():
  with pytest.raises(ValueError, match="obstacle_mix"):
    dataclasses.replace(stages.DEPTH_SCENE, obstacle_mix=(0.5, 0.5, 0.5))


@pytest.mark.slow
@pytest.mark.parametrize("task_id", TASK_IDS)
def test_every_task_builds_resets_and_steps(task_id):
  from conftest import build_env

  env = build_env(task_id, num_envs=2, play=False)
  try:
    for _ in range(3):
      obs, reward, *_ = zero_step(env)
    for group, value in obs.items():
      assert torch.isfinite(value).all(), group
    assert torch.isfinite(reward).all()
    assert obs["actor"].shape == (2, PROPRIO_DIM)
    assert obs["privileged"].shape == (2, PRIVILEGED_DIM)
    # The control step the curves and logs use is the task's own.
    assert env.step_dt == pytest.approx(CONTROL_DT_S)
    # The imitation term's detour reads the ball command where spec says it lies
    # (the walking task has a velocity command there instead).
    if task_id != stages.WALK_TASK_ID:
      command = env.command_manager.get_command("target")
      assert torch.equal(obs["actor"][:, BALL_COMMAND], command)
    assert ("depth" in obs) == (task_id == stages.DEPTH_TASK_ID)
  finally:
    env.close()


@pytest.mark.slow
def test_reward_manager_holds_the_papers_terms_and_weights(depth_env):
  manager = depth_env.reward_manager
  weights = {name: manager.get_term_cfg(name).weight for name in manager.active_terms}
  assert weights == PAPER_REWARD_WEIGHTS


@pytest.mark.slow
def test_ball_on_target_ends_as_success(depth_env):
  reset_with(depth_env, [scene(), scene()])
  ball = depth_env.scene["ball"]
  pose = ball.data.root_link_pose_w.clone()
  pose[0, :2] = depth_env.command_manager.get_term("target").target_w[0] + 0.3
  ball.write_root_link_pose_to_sim(pose)
  zero_step(depth_env)
  success = depth_env.termination_manager.get_term("success")
  assert success.tolist() == [True, False]


@pytest.mark.slow
def test_knocked_over_robot_ends_as_fall(depth_env):
  reset_with(depth_env, [scene(), scene()])
  robot = depth_env.scene["robot"]
  pose = robot.data.root_link_pose_w.clone()
  pose[1, 2] = 0.25
  pose[1, 3:] = torch.tensor([math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0])
  robot.write_root_link_pose_to_sim(pose)
  obs, *_ = zero_step(depth_env)
  assert depth_env.termination_manager.get_term("fall").tolist() == [False, True]
  # Env 1 was reset inside the step: its gait clock starts again at phase 0, like
  # after an explicit reset; env 0's clock has advanced one step.
  gait = obs["actor"][:, 69:71]  # after ang vel, gravity, joint pos/vel, actions
  torch.testing.assert_close(gait[1], torch.tensor([0.0, 1.0]))
  phase = 2 * math.pi * depth_env.step_dt / 0.7
  torch.testing.assert_close(gait[0], torch.tensor([math.sin(phase), math.cos(phase)]))


@pytest.mark.slow
def test_ball_beyond_two_metres_ends_as_lost(depth_env):
  reset_with(depth_env, [scene(ball_xy=(1.5, 0.0)), scene(ball_xy=(2.5, 0.0))])
  zero_step(depth_env)
  assert depth_env.termination_manager.get_term("ball_lost").tolist() == [False, True]


@pytest.mark.slow
def test_attacker_moves_at_its_speed_toward_the_ball(depth_env):
  speed = 0.3
  start = (2.0, 1.5)
  reset_with(
    depth_env,
    [
      scene(
        ball_xy=(0.5, 0.0), obstacle_xy=start, obstacle_mode=2, attacker_speed=speed
      ),
      scene(ball_xy=(0.5, 0.0), obstacle_xy=(2.0, 0.0), obstacle_mode=1),
    ],
  )
  term = depth_env.command_manager.get_term("target")
  before = term.obstacle_xy_w.clone()
  steps = round(1.0 / depth_env.step_dt)
  for _ in range(steps):
    zero_step(depth_env)
  moved = term.obstacle_xy_w - before
  assert moved[0].norm().item() == pytest.approx(
    speed * steps * depth_env.step_dt, rel=1e-3
  )
  ball_xy = depth_env.scene["ball"].data.root_link_pos_w[0, :2]
  heading = (ball_xy - before[0]) / (ball_xy - before[0]).norm()
  assert torch.dot(moved[0] / moved[0].norm(), heading).item() > 0.99
  assert moved[1].norm().item() == 0.0  # the static blocker stays
  # The simulator's mocap body is where the term says.
  mocap = depth_env.sim.data.mocap_pos[0, depth_env.scene["obstacle"].indexing.mocap_id]
  assert torch.allclose(mocap[:2], term.obstacle_xy_w[0])


@pytest.mark.slow
def test_privileged_observation_is_the_robot_frame_state(depth_env):
  reset_with(
    depth_env,
    [
      scene(robot_yaw=0.7, ball_xy=(0.4, 0.3), obstacle_xy=(1.5, 1.0), obstacle_mode=1),
      scene(robot_yaw=-1.0, ball_xy=(0.3, -0.4)),
    ],
  )
  obs, *_ = zero_step(depth_env)
  priv = obs["privileged"].numpy()
  robot = depth_env.scene["robot"].data
  ball = depth_env.scene["ball"].data
  term = depth_env.command_manager.get_term("target")
  for i in range(2):
    quat = robot.root_link_quat_w[i].numpy().astype(np.float64)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    rot = rot.reshape(3, 3)
    rel = ball.root_link_pos_w[i].numpy() - robot.root_link_pos_w[i].numpy()
    np.testing.assert_allclose(priv[i, 0:3], rot.T @ rel, atol=1e-4)
    np.testing.assert_allclose(
      priv[i, 3:6], rot.T @ ball.root_link_lin_vel_w[i].numpy(), atol=1e-4
    )
    yaw = math.atan2(rot[1, 0], rot[0, 0])
    c, s = math.cos(yaw), math.sin(yaw)
    yaw_rot = np.array([[c, -s], [s, c]])
    obs_rel = term.obstacle_xy_w[i].numpy() - robot.root_link_pos_w[i, :2].numpy()
    present = i == 0
    expected = yaw_rot.T @ obs_rel if present else np.zeros(2)
    np.testing.assert_allclose(priv[i, 6:8], expected, atol=1e-4)
    np.testing.assert_allclose(priv[i, 8:10], 0.0, atol=1e-6)  # static: no velocity
    assert priv[i, 10] == (1.0 if present else 0.0)


@pytest.mark.slow
def test_depth_image_shows_the_ball_where_the_camera_projects_it(depth_env):
  reset_with(depth_env, [scene(ball_xy=(1.2, 0.15)), scene(ball_xy=(0.6, -0.1))])
  head = depth_env.action_manager.get_term("head")
  for _ in range(10):  # let the head settle on the ball, given a perfect estimate
    head.set_ball_estimate(geometry.ball_pos_b(depth_env), torch.ones(2, dtype=bool))
    obs, *_ = zero_step(depth_env)
  ball_w = depth_env.scene["ball"].data.root_link_pos_w
  column, row, centre_depth = geometry.project_to_head_camera(depth_env, ball_w)
  depth = obs["depth"][:, 0] * 6.0  # undo the normalisation (far = 6 m)
  cam = geometry.camera_id(depth_env)
  cam_pos = depth_env.sim.data.cam_xpos[:, cam]
  for i in range(2):
    u, v = int(column[i]), int(row[i])
    assert 0 <= u < t1.DEPTH_WIDTH and 0 <= v < t1.DEPTH_HEIGHT
    distance = (ball_w[i] - cam_pos[i]).norm()
    # The ray through the ball's centre meets its surface one radius early.
    expected = (distance - BALL_RADIUS) * centre_depth[i] / distance
    assert depth[i, v, u].item() == pytest.approx(expected.item(), abs=0.03)
  assert metrics.ball_in_view(depth_env).tolist() == [1.0, 1.0]


@pytest.mark.slow
def test_blocked_flag_on_hand_built_geometry(depth_env):
  reset_with(
    depth_env,
    [
      scene(
        ball_xy=(0.5, 0.0),
        target_xy=(4.0, 0.0),
        obstacle_xy=(1.5, 0.5),
        obstacle_mode=1,
      ),
      scene(
        ball_xy=(0.5, 0.0),
        target_xy=(4.0, 0.0),
        obstacle_xy=(-0.5, 0.0),
        obstacle_mode=1,
      ),
    ],
  )
  assert metrics.blocked(depth_env).tolist() == [1.0, 0.0]
  clearance = metrics.ball_obstacle_clearance(depth_env)
  assert clearance[0].item() == pytest.approx(
    math.hypot(1.0, 0.5) - 0.11 - 0.22, abs=0.01
  )


def test_depth_image_maps_misses_to_far_and_clips_to_near_far():
  """The observation's depth on a frame built by hand: misses (0) read as far,
  values clip to [near, far], everything divided by far; bit for bit the
  reference formula (a where, then a clamp, then a division)."""
  from types import SimpleNamespace

  from dribblelab.tasks.dribble.mdp.observations import depth_image

  raw = torch.tensor([0.0, 0.05, 0.3, 2.5, 7.0, 11.0, 0.0]).view(1, 1, 7, 1)
  raw = raw.permute(0, 2, 3, 1).contiguous()  # [B, H, W, 1], the sensor's layout
  sensor = SimpleNamespace(data=SimpleNamespace(depth=raw.clone()))
  env = SimpleNamespace(scene={"cam": sensor})
  image = depth_image(env, "cam", near=0.1, far=10.0)
  expected = torch.tensor([1.0, 0.01, 0.03, 0.25, 0.7, 1.0, 1.0]).view(1, 1, 7, 1)
  assert image.shape == (1, 1, 7, 1)
  assert torch.allclose(image, expected)
  permuted = raw.permute(0, 3, 1, 2)
  reference = torch.where(permuted <= 0.0, torch.full_like(permuted, 10.0), permuted)
  assert torch.equal(image, reference.clamp(min=0.1, max=10.0) / 10.0)
  assert torch.equal(sensor.data.depth, raw)  # the sensor's frame is untouched


@pytest.mark.slow
def test_touching_a_static_blocker_ends_a_halt_episode_and_an_attacker_does_not(
  depth_env,
):
  # Both obstacles stand 0.3 m ahead of the robot's centre: their 0.22 m radius
  # reaches into its trunk. Env 0's is a static blocker, env 1's an attacker.
  against = dict(ball_xy=(0.8, 0.0), obstacle_xy=(0.3, 0.0))
  reset_with(
    depth_env,
    [
      scene(**against, obstacle_mode=1),
      scene(**against, obstacle_mode=2, attacker_speed=0.1),
    ],
  )
  zero_step(depth_env)
  sensor = "robot_obstacle_contact"
  assert rewards.contact_indicator(depth_env, sensor).tolist() == [1.0, 1.0]
  assert terminations.robot_touched_blocker(depth_env, sensor).tolist() == [True, False]
  # A static blocker 2 m ahead touches nothing and ends nothing.
  reset_with(
    depth_env, [scene(ball_xy=(0.5, 0.0), obstacle_xy=(2.0, 0.0), obstacle_mode=1)] * 2
  )
  zero_step(depth_env)
  assert terminations.robot_touched_blocker(depth_env, sensor).tolist() == [
    False,
    False,
  ]
