"""The MuJoCo C backend against mjlab's Warp simulation, on the same states."""

from __future__ import annotations

import pytest
import torch
from scenes import reset_with, scene

from dribblelab.errors import DribbleError
from dribblelab.robots import t1
from dribblelab.sim import resolve_backend

STATE_FIELDS = ("qpos", "qvel", "ctrl", "mocap_pos", "mocap_quat")
NUM_ENVS = 4


def _zero_actions(env) -> torch.Tensor:
  return torch.zeros(env.num_envs, env.action_manager.total_action_dim)


def _scenes() -> list:
  return [
    scene(ball_xy=(0.5, 0.0)),
    scene(robot_yaw=0.8, ball_xy=(0.4, 0.2), obstacle_xy=(1.5, 0.5), obstacle_mode=1),
    scene(
      ball_xy=(0.6, -0.1), obstacle_xy=(2.0, 1.0), obstacle_mode=2, attacker_speed=0.3
    ),
    scene(robot_xy=(0.3, -0.2), robot_yaw=-1.2, ball_xy=(0.45, 0.1)),
  ]


@pytest.fixture(scope="module")
def backends():
  """Stage 3 on both backends, reset into the same hand-built scenes."""
  from conftest import build_env

  envs = {
    sim: build_env("Dribble-T1-Stage3", NUM_ENVS, sim=sim) for sim in ("mujoco", "warp")
  }
  yield envs
  for env in envs.values():
    env.close()


def _reset_both(envs) -> None:
  for env in envs.values():
    reset_with(env, _scenes())


def test_backend_choice_and_bad_input():
  assert resolve_backend("auto", "cpu") == "mujoco"
  assert resolve_backend("auto", "cuda:0") == "warp"
  assert resolve_backend("warp", "cpu") == "warp"
  with pytest.raises(DribbleError, match="unknown simulation backend 'bullet'"):
    resolve_backend("bullet", "cpu")
  with pytest.raises(DribbleError, match="runs on the CPU"):
    resolve_backend("mujoco", "cuda:0")


@pytest.mark.slow
def test_reset_state_observations_and_rewards_match(backends):
  """On one synced state (just after the same reset), every observation term and
  every reward term is the same on both backends."""
  _reset_both(backends)
  c, w = backends["mujoco"], backends["warp"]
  for field in STATE_FIELDS:
    torch.testing.assert_close(
      getattr(c.sim.data, field)._tensor, getattr(w.sim.data, field)._tensor
    )
  obs_c, obs_w = c.observation_manager.compute(), w.observation_manager.compute()
  for group in obs_w:
    torch.testing.assert_close(obs_c[group], obs_w[group], atol=1e-4, rtol=1e-4)
  c.reward_manager.compute(dt=c.step_dt)
  w.reward_manager.compute(dt=w.step_dt)
  names = w.reward_manager.active_terms
  # Tolerance: float32 kinematics from two engines, a few ulp of metres.
  torch.testing.assert_close(
    c.reward_manager._step_reward,
    w.reward_manager._step_reward,
    atol=1e-4,
    rtol=1e-4,
    msg=lambda m: f"reward terms {names}: {m}",
  )


@pytest.mark.slow
def test_one_env_step_agrees(backends):
  """From the same state and actions, one env step (4 substeps) agrees to 1e-3 in
  qpos and 5e-2 in qvel. The two engines share MuJoCo's model and solver but not
  their float precision (Warp float32, C float64): a soft contact's penetration,
  of the order of a millimetre (the ball resting on the ground), settles to values
  that differ by a fraction of that, and velocities of a 2-substep-old contact
  impulse differ by a few cm/s; the joints themselves agree far closer."""
  _reset_both(backends)
  generator = torch.Generator().manual_seed(0)
  actions = 0.3 * torch.randn(NUM_ENVS, 21, generator=generator)
  for env in backends.values():
    env.step(actions)
  c, w = backends["mujoco"], backends["warp"]
  torch.testing.assert_close(
    c.sim.data.qpos._tensor, w.sim.data.qpos._tensor, atol=1e-3, rtol=0
  )
  robot = c.scene["robot"].indexing.joint_q_adr
  torch.testing.assert_close(
    c.sim.data.qpos._tensor[:, robot],
    w.sim.data.qpos._tensor[:, robot],
    atol=1e-4,
    rtol=0,
  )
  torch.testing.assert_close(
    c.sim.data.qvel._tensor, w.sim.data.qvel._tensor, atol=5e-2, rtol=0
  )
  torch.testing.assert_close(c.reward_buf, w.reward_buf, atol=1e-2, rtol=1e-2)


@pytest.mark.slow
def test_fifty_step_rollouts_agree_statistically(backends):
  """Two engines diverge chaotically, so 50 steps (1 s) compare in distribution:
  trunk height, ball travel and foot contact share."""
  _reset_both(backends)
  generator = torch.Generator().manual_seed(1)
  actions = [0.2 * torch.randn(NUM_ENVS, 21, generator=generator) for _ in range(50)]
  stats = {}
  for sim, env in backends.items():
    start = env.scene["ball"].data.root_link_pos_w[:, :2].clone()
    heights, contacts = [], []
    for a in actions:
      env.step(a)
      heights.append(env.scene["robot"].data.root_link_pos_w[:, 2].clone())
      contacts.append(env.scene["feet_ground_contact"].data.found.float().mean())
    travel = (env.scene["ball"].data.root_link_pos_w[:, :2] - start).norm(dim=-1)
    stats[sim] = (
      torch.stack(heights).mean(),
      travel.mean(),
      torch.stack(contacts).mean(),
    )
  (h_c, t_c, f_c), (h_w, t_w, f_w) = stats["mujoco"], stats["warp"]
  assert h_c.item() == pytest.approx(h_w.item(), abs=0.02)
  assert t_c.item() == pytest.approx(t_w.item(), abs=0.05)
  assert f_c.item() == pytest.approx(f_w.item(), abs=0.1)


@pytest.mark.slow
def test_hand_built_contacts_give_the_same_flags(backends):
  """Ball pressed into a shin (non-foot ball contact), robot inside the obstacle,
  feet on the ground: the native contact sensors agree."""
  shin_ball = scene(ball_xy=(0.02, 0.1))  # overlaps the left shank at reset
  inside_obstacle = scene(ball_xy=(1.5, 0.0), obstacle_xy=(0.15, 0.0), obstacle_mode=1)
  for env in backends.values():
    reset_with(env, [shin_ball, inside_obstacle, scene(), scene(ball_xy=(1.0, 0.5))])
    # Sensors of the synced reset state itself: a step would let the overlaps
    # push the bodies apart, differently on each engine.
    env.sim.forward()
    env.scene.update(dt=0.0)
  flags = {}
  for sim, env in backends.items():
    flags[sim] = {
      name: env.scene[name].data.found.bool().any(dim=-1)
      for name in (
        "feet_ground_contact",
        "nonfoot_ball_contact",
        "robot_obstacle_contact",
        "ball_obstacle_contact",
      )
    }
  for name, found in flags["warp"].items():
    assert flags["mujoco"][name].tolist() == found.tolist(), name
  c = flags["mujoco"]
  assert c["feet_ground_contact"].all()
  assert c["robot_obstacle_contact"].tolist() == [False, True, False, False]
  assert c["nonfoot_ball_contact"].tolist() == [True, False, False, False]


@pytest.mark.slow
def test_attacker_head_and_auto_reset_behave_as_on_warp(backends):
  _reset_both(backends)
  for _ in range(10):
    for env in backends.values():
      env.step(_zero_actions(env))
  c, w = backends["mujoco"], backends["warp"]
  term_c, term_w = (e.command_manager.get_term("target") for e in (c, w))
  torch.testing.assert_close(
    term_c.obstacle_xy_w, term_w.obstacle_xy_w, atol=1e-3, rtol=0
  )
  assert (term_c.obstacle_xy_w[2] - term_w.obstacle_xy_w[2]).norm() < 1e-3
  head = c.scene["robot"].find_joints(t1.HEAD_JOINTS, preserve_order=True)[0]
  torch.testing.assert_close(
    c.scene["robot"].data.joint_pos[:, head],
    w.scene["robot"].data.joint_pos[:, head],
    atol=2e-2,
    rtol=0,
  )
  # Knock env 0 over: the fall ends the episode and auto-reset puts it back.
  for env in backends.values():
    root = env.scene["robot"].data.root_link_pose_w.clone()
    root[0, 2] = 0.2
    env.scene["robot"].write_root_link_pose_to_sim(root)
    _, _, terminated, _, _ = env.step(_zero_actions(env))
    assert terminated.tolist()[0]
    assert env.episode_length_buf[0].item() == 0
    assert env.scene["robot"].data.root_link_pos_w[0, 2].item() > 0.5


@pytest.mark.slow
def test_raycast_depth_sees_what_warps_camera_sees():
  """Same states, horizon and ball in view: hits and misses in the same pixels, 99%
  of pixels within 1 cm."""
  from conftest import build_env

  envs = {sim: build_env("Dribble-T1-Depth", 2, sim=sim) for sim in ("mujoco", "warp")}
  try:
    for env in envs.values():
      reset_with(
        env, [scene(ball_xy=(1.2, 0.1)), scene(robot_yaw=0.5, ball_xy=(2.0, 0.3))]
      )
      head = env.scene["robot"].find_joints(t1.HEAD_JOINTS, preserve_order=True)[0]
      joints = env.scene["robot"].data.joint_pos.clone()
      joints[:, head[1]] = 0.05  # pitch nearly level: the horizon splits the image
      env.scene["robot"].write_joint_position_to_sim(joints)
      env.sim.forward()
      env.sim.sense()
    depth_c = envs["mujoco"].scene["head_depth"].data.depth
    depth_w = envs["warp"].scene["head_depth"].data.depth
    hit_c, hit_w = depth_c > 0, depth_w > 0
    assert 0.2 < hit_w.float().mean().item() < 0.9  # sky and ground both in view
    assert (hit_c == hit_w).float().mean().item() >= 0.999
    close = ((depth_c - depth_w).abs() < 0.01) | ~(hit_c & hit_w)
    assert close.float().mean().item() >= 0.99
  finally:
    for env in envs.values():
      env.close()


def test_the_depth_task_at_stride_2_gives_each_block_its_centre_rays_depth():
  """``set_depth_stride(cfg, 2)``: the frames stay 108 x 192, each 2 x 2 block holds
  one value, and it is the depth at the block's centre. On the ground, planar
  depth's inverse is linear in the pixel's coordinates, so the centre's depth lies
  between the four full-resolution pixels' least and greatest: checked on every
  block whose four pixels hit something within 10% of one another."""
  from conftest import build_env

  states = [scene(ball_xy=(1.2, 0.1)), scene(robot_yaw=0.5, ball_xy=(2.0, 0.3))]
  frames = {}
  for stride in (1, 2):
    env = build_env("Dribble-T1-Depth", 2, sim="mujoco", depth_stride=stride)
    try:
      reset_with(env, states)
      env.sim.forward()
      env.sim.sense()
      assert env.sim._depth._cast[0].height == 108 // stride
      frames[stride] = env.scene["head_depth"].data.depth[..., 0].clone()
    finally:
      env.close()
  full, strided = (frames[s].reshape(2, 54, 2, 96, 2) for s in (1, 2))
  assert frames[2].shape == (2, 108, 192)
  assert (strided == strided[:, :, :1, :, :1]).all()
  low, high = full.amin(dim=(2, 4)), full.amax(dim=(2, 4))
  smooth = (low > 0) & (high - low < 0.1 * low)
  assert smooth.float().mean() > 0.3  # the ground below the horizon
  value = strided[:, :, 0, :, 0]
  inside = (value >= low * (1 - 1e-5)) & (value <= high * (1 + 1e-5))
  assert inside[smooth].float().mean() >= 0.99
  # The sky stays sky: blocks all misses at full resolution are misses here.
  assert (value[high == 0] == 0).all()


@pytest.mark.slow
def test_culled_depth_equals_full_ray_casting():
  """The culling (ground met analytically, MuJoCo's ray casting only near other
  geoms) changes no pixel against casting every ray, on states with the ground,
  the sky, the robot's own body, the ball and the obstacle in view."""
  import mujoco
  import numpy as np
  from conftest import build_env, cast_every_ray

  env = build_env("Dribble-T1-Depth", 6, sim="mujoco")
  try:
    generator = torch.Generator().manual_seed(2)
    for _ in range(20):
      env.step(0.5 * torch.randn(6, 21, generator=generator))
    head = env.scene["robot"].find_joints(t1.HEAD_JOINTS, preserve_order=True)[0]
    joints = env.scene["robot"].data.joint_pos.clone()
    joints[:3, head[1]] = torch.tensor([0.05, -0.3, 0.8])  # horizon, sky, feet
    env.scene["robot"].write_joint_position_to_sim(joints)
    env.sim.forward()
    renderer = env.sim._depth
    model, data = env.sim.mj_model, mujoco.MjData(env.sim.mj_model)
    camera = renderer._cameras[0]
    qpos = env.sim._bound("qpos")
    mocap_pos, mocap_quat = env.sim._bound("mocap_pos"), env.sim._bound("mocap_quat")
    renderer.render(qpos, mocap_pos, mocap_quat)
    culled = renderer.depth[camera.cam_id][..., 0].reshape(env.num_envs, -1).numpy()
    sky = 0
    for i in range(env.num_envs):
      data.qpos[:] = qpos[i]
      data.mocap_pos[:] = mocap_pos[i]
      data.mocap_quat[:] = mocap_quat[i]
      mujoco.mj_kinematics(model, data)
      mujoco.mj_camlight(model, data)
      full, _ = cast_every_ray(model, data, camera.cam_id, renderer._rays[0])
      np.testing.assert_allclose(culled[i], full, atol=1e-5, rtol=0)
      sky += int((full == 0).sum())
    assert sky > 0  # the sky was in view somewhere
  finally:
    env.close()


@pytest.mark.slow
def test_chase_frames_are_rendered_when_read_and_show_the_current_state(monkeypatch):
  """On MuJoCo C, Warp renders the video camera only when a frame is read, at
  most once per step, and the frame it gives is the state's after that step."""
  from mjlab.sim.sim import Simulation

  from dribblelab.eval.frames import chase_rgb
  from dribblelab.eval.rollout import build_eval_env

  renders = []
  warp_sense = Simulation.sense
  monkeypatch.setattr(
    Simulation, "sense", lambda sim: (renders.append(1), warp_sense(sim))
  )
  env = build_eval_env("no_obstacle", 1, "cpu", vision=True, video=True, sim="mujoco")
  try:
    env.reset()
    generator = torch.Generator().manual_seed(0)
    for _ in range(3):
      env.step(0.3 * torch.randn(1, 21, generator=generator))
    assert not renders  # the policy's depth image needs no Warp render
    before = chase_rgb(env).copy()  # a view of Warp's buffer otherwise
    assert chase_rgb(env) is not None and len(renders) == 1  # once per step
    for _ in range(15):
      env.step(0.3 * torch.randn(1, 21, generator=generator))
    after = chase_rgb(env)
    assert len(renders) == 2
    changed = (before.astype(int) - after.astype(int)).any(axis=-1).mean()
    assert changed > 0.01  # not a stale frame: the robot has moved in it
  finally:
    env.close()
