"""The robot runtime (issue 26): sidecar, observation, head law, command, safety,
the wire format, Booster's LowCmd, parity with the simulator's observation, and
a session through the sim transport in a process that imports no torch."""

from __future__ import annotations

import dataclasses
import json
import math
import socket
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from dribblelab.robot import wire
from dribblelab.robot.command import TargetTracker, trunk_to_heading
from dribblelab.robot.head import HeadLaw
from dribblelab.robot.observation import (
  gait_clock,
  preprocess_depth,
  projected_gravity,
  proprio,
  tilt_rad,
)
from dribblelab.robot.runtime import Fault, PolicySession, Runtime
from dribblelab.robot.sidecar import SidecarError, load_sidecar
from dribblelab.robot.state import RobotState
from dribblelab.robot.transports import quat_from_rpy, resize_nearest

MODELS = Path(__file__).resolve().parents[1] / "src" / "dribblelab" / "models"
SIDECAR = MODELS / "shipped-deployable.json"
ONNX = MODELS / "shipped-deployable.onnx"


@pytest.fixture(scope="module")
def sidecar():
  return load_sidecar(SIDECAR)


def _state(sidecar, **overrides) -> RobotState:
  fields = dict(
    stamp_s=0.0,
    q=sidecar.default_pos.copy(),
    dq=np.zeros(23),
    gyro=np.zeros(3),
    quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]),
    odom_xy_yaw=np.zeros(3),
    depth_m=np.full((sidecar.depth.height, sidecar.depth.width), 2.0, np.float32),
  )
  fields.update(overrides)
  return RobotState(**fields)


def test_the_shipped_sidecar_loads_in_hardware_order(sidecar):
  assert sidecar.joint_order[:2] == ("AAHead_yaw", "Head_pitch")
  assert len(sidecar.joint_order) == 23 and len(sidecar.action_index) == 21
  assert sidecar.rate_hz == 50.0 and sidecar.proprio_dim == 73
  assert sidecar.layout["ball_velocity_command"] == slice(71, 73)
  assert np.all(sidecar.limits[:, 0] < sidecar.limits[:, 1])
  assert sidecar.kp[sidecar.joint_order.index("Left_Knee_Pitch")] == 240.0
  assert math.isclose(sidecar.max_tilt_rad, math.radians(60))


def test_a_sidecar_the_robot_cannot_run_is_refused(tmp_path):
  with pytest.raises(SidecarError, match="deployable"):
    load_sidecar(MODELS / "shipped-privileged.json")
  data = json.loads(SIDECAR.read_text())
  del data["joints"]["limits_rad"]
  old = tmp_path / "old.json"
  old.write_text(json.dumps(data))
  with pytest.raises(SidecarError, match="joints.limits_rad.*export the policy again"):
    load_sidecar(old)


def test_the_observation_is_built_term_by_term(sidecar):
  # A trunk pitched 0.2 rad forward: gravity leans toward +x in the trunk frame.
  quat = np.array([math.cos(0.1), 0.0, math.sin(0.1), 0.0])
  q = sidecar.default_pos.copy()
  knee = sidecar.joint_order.index("Left_Knee_Pitch")
  q[knee] += 0.3
  state = _state(sidecar, q=q, gyro=np.array([0.1, -0.2, 0.3]), quat_wxyz=quat)
  last = np.arange(21, dtype=np.float32) / 10
  obs = proprio(sidecar, state, last, 0.25, np.array([0.5, -0.1]))[0]
  lay = sidecar.layout
  assert obs.shape == (73,)
  assert np.allclose(obs[lay["base_ang_vel"]], [0.1, -0.2, 0.3])
  assert np.allclose(
    obs[lay["projected_gravity"]], [math.sin(0.2), 0, -math.cos(0.2)], atol=1e-6
  )
  body = list(sidecar.action_index)
  joint_pos = obs[lay["joint_pos"]]
  assert (
    joint_pos[body.index(knee)] == pytest.approx(0.3) and np.sum(joint_pos != 0) == 1
  )
  assert np.allclose(obs[lay["actions"]], last)
  assert np.allclose(obs[lay["gait_phase"]], [1.0, 0.0], atol=1e-7)  # sin, cos of pi/2
  assert np.allclose(obs[lay["ball_velocity_command"]], [0.5, -0.1])
  assert tilt_rad(quat) == pytest.approx(0.2)
  assert np.allclose(gait_clock(0.0), [0.0, 1.0])


def test_depth_is_preprocessed_as_in_training(sidecar):
  raw = np.full((108, 192), 3.0, np.float32)
  raw[0, 0], raw[0, 1], raw[0, 2], raw[0, 3] = 0.0, np.nan, 0.05, 9.0
  out = preprocess_depth(raw, sidecar.depth)
  assert out.shape == (1, 1, 108, 192)
  assert out[0, 0, 0, :4].tolist() == pytest.approx([1.0, 1.0, 0.1 / 6.0, 1.0])
  assert out[0, 0, 5, 5] == pytest.approx(0.5)
  with pytest.raises(ValueError, match="resolution"):
    preprocess_depth(np.zeros((480, 848)), sidecar.depth)
  small = resize_nearest(
    np.arange(480 * 848, dtype=np.float32).reshape(480, 848), 108, 192
  )
  assert small.shape == (108, 192) and small[0, 0] == 2 * 848 + 2


def test_the_head_aims_searches_and_respects_its_rate(sidecar):
  side = sidecar
  low, high = side.limits[side.head_index, 0], side.limits[side.head_index, 1]
  head = HeadLaw(side.head, low, high)
  pivot = side.head.pivot_in_trunk_m
  # A ball 1 m ahead and 1 m to the left of the pivot, level with it.
  goal = head.aim(pivot + np.array([1.0, 1.0, 0.0]))
  assert goal == pytest.approx([math.pi / 4, 0.0])
  start = head.target.copy()
  step = head.step(pivot + np.array([1.0, 1.0, 0.0]), True, 0.02)
  assert np.abs(step - start).max() == pytest.approx(side.head.rate_limit_rad_s * 0.02)
  head.reset()
  for _ in range(200):
    seen = head.step(np.zeros(3), False, 0.02)
  # Searching for 4 s of a 3 s sweep: yaw = 1.2 sin(2 pi 4/3), pitch at 45 deg.
  assert seen[0] == pytest.approx(1.2 * math.sin(2 * math.pi * 4 / 3), abs=0.02)
  assert seen[1] == pytest.approx(side.head.search_pitch_rad)


def test_the_head_aims_above_the_ball_by_its_offset_and_reads_old_sidecars(
  sidecar, tmp_path
):
  side = sidecar
  low, high = side.limits[side.head_index, 0], side.limits[side.head_index, 1]
  assert side.head.aim_pitch_offset_rad == 0.0  # a sidecar without the setting
  ball = side.head.pivot_in_trunk_m + np.array([1.0, 0.0, -1.0])  # 45 deg down
  offset = dataclasses.replace(side.head, aim_pitch_offset_rad=0.2)
  plain, above = HeadLaw(side.head, low, high), HeadLaw(offset, low, high)
  for _ in range(100):
    aimed, raised = plain.step(ball, True, 0.02), above.step(ball, True, 0.02)
  assert aimed == pytest.approx([0.0, math.pi / 4])
  assert raised == pytest.approx([0.0, math.pi / 4 - 0.2])
  data = json.loads(SIDECAR.read_text())
  data["control"]["head_controller"]["aim_pitch_offset_rad"] = 0.2
  written = tmp_path / "deployable.json"
  written.write_text(json.dumps(data))
  assert load_sidecar(written).head.aim_pitch_offset_rad == 0.2


def test_the_command_points_from_the_estimated_ball_to_the_target():
  tracker = TargetTracker(np.array([3.0, 0.0]), speed_mps=0.6, success_radius_m=0.75)
  # The robot stands at (1, 1) of its start frame facing +y; the module sees the
  # ball 0.5 m ahead, at (1, 1.5).
  quat = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
  pose = np.array([1.0, 1.0, math.pi / 2])
  tracker.update_ball(np.array([0.5, 0.0, -0.5]), quat, pose)
  assert tracker.ball_xy == pytest.approx([1.0, 1.5])
  command = tracker.command(quat, pose)
  to_target = np.array([3.0, 0.0]) - np.array([1.0, 1.5])
  world = 0.6 * to_target / np.linalg.norm(to_target)
  # World to heading frame: rotate by -90 deg.
  assert command == pytest.approx([world[1], -world[0]])
  # The ball stays where it was seen when the robot then turns and moves.
  turned = np.array([math.cos(0.3), 0.0, 0.0, math.sin(0.3)])
  tracker.command(turned, np.array([0.0, 0.0, 0.6]))
  assert tracker.ball_xy == pytest.approx([1.0, 1.5])
  tracker.update_ball(
    np.array([0.5, 0.0, 0.0]), quat, np.array([2.5, -1.0, math.pi / 2])
  )
  assert tracker.command(quat, np.array([2.5, -1.0, math.pi / 2])) == pytest.approx(
    [0, 0]
  )
  # Before any estimate the ball is assumed 0.45 m ahead.
  fresh = TargetTracker(np.array([3.0, 0.0]), 0.6, 0.75)
  assert fresh.command(np.array([1.0, 0, 0, 0]), np.zeros(3)) == pytest.approx([0.6, 0])
  # A tilted trunk's estimate is levelled into the heading frame first.
  pitched = np.array([math.cos(0.2), 0.0, math.sin(0.2), 0.0])
  level = trunk_to_heading(pitched, np.array([1.0, 0.0, 0.0]))
  assert level == pytest.approx([math.cos(0.4), 0.0])


def test_quat_from_rpy_matches_the_tilt_it_describes():
  assert tilt_rad(quat_from_rpy(0.3, 0.0, 1.0)) == pytest.approx(0.3)
  assert tilt_rad(quat_from_rpy(0.0, -0.4, -2.0)) == pytest.approx(0.4)
  assert projected_gravity(quat_from_rpy(0, 0, 0.7)) == pytest.approx([0, 0, -1])


@pytest.fixture(scope="module")
def session(sidecar):
  return PolicySession(ONNX, sidecar)


def test_faults_end_the_step_and_targets_stay_in_their_limits(sidecar, session):
  now = [10.0]
  runtime = Runtime(
    sidecar,
    session,
    TargetTracker(np.array([3.0, 0.0]), 0.6, 0.75),
    clock=lambda: now[0],
  )
  info = runtime.step(_state(sidecar, stamp_s=10.0))
  assert np.all(info.command.q >= sidecar.limits[:, 0])
  assert np.all(info.command.q <= sidecar.limits[:, 1])
  assert np.array_equal(info.command.kp, sidecar.kp)
  assert info.outputs["hidden_out"].shape == (1, 256)
  with pytest.raises(Fault, match="ms old"):
    runtime.step(_state(sidecar, stamp_s=10.0 - 0.07))  # 3.5 periods
  with pytest.raises(Fault, match="fall threshold"):
    runtime.step(_state(sidecar, stamp_s=10.0, quat_wxyz=quat_from_rpy(1.1, 0, 0)))
  with pytest.raises(Fault, match="NaN"):
    runtime.step(_state(sidecar, stamp_s=10.0, gyro=np.array([0.0, np.nan, 0.0])))
  with pytest.raises(Fault, match="depth"):
    runtime.step(_state(sidecar, stamp_s=10.0, depth_m=None))
  # Targets beyond a joint's range are clamped into it, and counted.
  narrow = sidecar.limits.copy()
  narrow[sidecar.action_index] = sidecar.default_pos[sidecar.action_index, None]
  tight = Runtime(
    dataclasses.replace(sidecar, limits=narrow),
    session,
    TargetTracker(np.array([3.0, 0.0]), 0.6, 0.75),
    clock=lambda: now[0],
  )
  clamped = tight.step(_state(sidecar, stamp_s=10.0))
  body = sidecar.action_index
  assert np.array_equal(clamped.command.q[body], sidecar.default_pos[body])
  assert clamped.clamped == np.sum(
    np.abs(info.command.q[body] - sidecar.default_pos[body]) > 0
  )


def test_the_wire_carries_arrays_and_never_code():
  left, right = socket.socketpair()
  try:
    arrays = {"q": np.arange(23.0), "depth_m": np.ones((108, 192), np.float32)}
    wire.send(left, "state", {"label": "x"}, arrays)
    kind, meta, got = wire.receive(right)
    assert kind == "state" and meta == {"label": "x"}
    assert np.array_equal(got["q"], arrays["q"]) and got["depth_m"].dtype == np.float32
    with pytest.raises(ValueError, match="cannot be sent"):
      wire.send(left, "state", arrays={"o": np.array([object()])})
    left.sendall(b"\x00\x00\x00\x05{bad}")
    with pytest.raises(wire.WireError, match="malformed"):
      wire.receive(right)
    for specs in (
      [{"name": "x", "dtype": "float32", "shape": [-2, 4]}],
      [{"name": "x", "shape": [1]}],
      {"name": "x"},
      [{"name": "x", "dtype": "float32", "shape": ["3"]}],
    ):
      header = json.dumps({"kind": "state", "meta": {}, "arrays": specs}).encode()
      left.sendall(len(header).to_bytes(4, "big") + header)
      with pytest.raises(wire.WireError):
        wire.receive(right)
  finally:
    left.close()
    right.close()


def test_booster_lowcmd_is_built_in_the_hardware_order(sidecar):
  pytest.importorskip("booster_robotics_sdk_python")
  from dribblelab.robot.state import JointCommand
  from dribblelab.robot.transports import BoosterTransport

  transport = BoosterTransport("lo", 23, depth=None, dry_run=True)
  command = JointCommand(
    q=np.arange(23.0) / 10,
    dq=np.zeros(23),
    kp=sidecar.kp,
    kd=sidecar.kd,
    tau=np.zeros(23),
  )
  low = transport.low_cmd(command)
  assert len(low.motor_cmd) == 23
  knee = sidecar.joint_order.index("Left_Knee_Pitch")
  assert low.motor_cmd[knee].q == pytest.approx(knee / 10)
  assert low.motor_cmd[knee].kp == pytest.approx(240.0)
  assert low.cmd_type == transport.sdk.LowCmdType.SERIAL


@contextmanager
def _simulated_robot(condition: str):
  """One simulated env of ``condition``, its head commanded as the robot's is, and
  the runtime's view of it with odometry started at the robot's pose; yields
  (env, robot, the first observation) and closes the env after."""
  from dribblelab.eval.robot_sim import RemoteRobot, RobotSimConfig
  from dribblelab.eval.rollout import build_eval_env

  env = build_eval_env(
    condition, 1, "cpu", vision=True, sim="mujoco", head_mode="commanded"
  )
  try:
    obs, _ = env.reset()
    robot = RemoteRobot(
      env, None, RobotSimConfig(out=Path("unused"), onnx=ONNX, odom_drift=0)
    )
    robot.odometry.start(*robot._pose())
    yield env, robot, obs
  finally:
    env.close()


@pytest.mark.slow
def test_the_runtime_observation_equals_the_simulators(sidecar):
  """The runtime's observation, built from the simulated robot's raw readings,
  is the actor observation the simulator itself computes."""
  import torch

  with _simulated_robot("static") as (env, robot, obs):
    for step in range(5):
      action = torch.full((1, 21), 0.1 * step)
      obs, *_ = env.step(action)
    reading = robot._reading()
    state = _state(sidecar, **{k: reading[k] for k in ("q", "dq", "gyro", "quat_wxyz")})
    command = env.command_manager.get_command("target")[0].numpy()
    gait = env.command_manager.get_term("gait").phase[0].item()
    ours = proprio(sidecar, state, action[0].numpy(), gait, command)[0]
    assert ours == pytest.approx(obs["actor"][0].numpy(), abs=1e-5)
    depth = preprocess_depth(reading["depth_m"], sidecar.depth)
    assert depth == pytest.approx(obs["depth"].numpy(), abs=1e-6)


@pytest.mark.slow
def test_a_sim_session_runs_in_a_process_without_torch(tmp_path):
  out = tmp_path / "robot"
  done = subprocess.run(
    [
      sys.executable,
      "-m",
      "dribblelab.cli",
      "robot",
      "--transport",
      "sim",
      "--trials",
      "1",
    ]
    + ["--max-steps", "60", "--out", str(out)],
    capture_output=True,
    text=True,
    timeout=600,
  )
  assert done.returncode == 0, done.stderr[-2000:]
  summary = json.loads((out / "runtime_summary.json").read_text())
  assert summary["steps"] == 60 and summary["faults"] == []
  assert summary["runtime_process_imported"] == []
  rows = (out / "runtime.jsonl").read_text().splitlines()
  assert len(rows) == 60 and len(json.loads(rows[0])["q_target"]) == 23


def test_a_network_output_that_is_not_finite_is_a_fault(sidecar, session, monkeypatch):
  runtime = Runtime(
    sidecar, session, TargetTracker(np.array([3.0, 0.0]), 0.6, 0.75), clock=lambda: 0.0
  )
  real_run = session.run

  def poisoned(*args):
    out = real_run(*args)
    out["action"] = np.full_like(out["action"], np.nan)
    return out

  monkeypatch.setattr(session, "run", poisoned)
  with pytest.raises(Fault, match="'action' holds NaN"):
    runtime.step(_state(sidecar, stamp_s=0.0))


@pytest.mark.slow
def test_the_runtime_keeps_step_with_the_simulator_over_an_episode(sidecar, session):
  """20 control steps of the runtime on the simulated robot's readings: its gait
  clock and last action are the ones the simulator's observation holds, and the
  command it computes from its own ball estimate points where the simulator's,
  from the true ball, does."""
  import torch

  from dribblelab.robots import t1

  with _simulated_robot("no_obstacle") as (env, robot, obs):
    term = env.command_manager.get_term("target")
    target = robot.odometry.to_start_frame(term.target_w[0].numpy(), 0.0)[:2]
    runtime = Runtime(
      sidecar, session, TargetTracker(target, float(term.ball_speed_command[0]), 0.75)
    )
    lay = sidecar.layout
    angles = []
    for _ in range(20):
      reading = robot._reading()
      state = RobotState(stamp_s=runtime.clock(), **reading)
      sim_gait = obs["actor"][0, lay["gait_phase"]].numpy()
      ours_gait = gait_clock(runtime.gait_phase)
      assert ours_gait == pytest.approx(sim_gait, abs=1e-5)
      info = runtime.step(state)
      sim_command = obs["actor"][0, lay["ball_velocity_command"]].numpy()
      cos = np.dot(info.ball_command_b, sim_command) / (
        np.linalg.norm(info.ball_command_b) * np.linalg.norm(sim_command)
      )
      angles.append(math.degrees(math.acos(min(1.0, cos))))
      targets = info.command.q
      robot.head.set_commanded(
        torch.tensor(targets[robot.head_joints], dtype=torch.float32)[None]
      )
      action = (targets[robot.body] - robot.default[robot.body]) / t1.ACTION_SCALE_RAD
      obs, *_ = env.step(torch.tensor(action, dtype=torch.float32)[None])
      assert obs["actor"][0, lay["actions"]].numpy() == pytest.approx(
        action.astype(np.float32), abs=1e-5
      )
    # After the module's first estimates the two commands point alike.
    assert np.median(angles[5:]) < 15.0, angles
