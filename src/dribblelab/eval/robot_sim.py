"""A simulated T1 for the robot runtime: the evaluation protocol's scenes on
MuJoCo C, played to a runtime in another process over a loopback socket.

Run by `dribble robot --transport sim` as ``python -m dribblelab.eval.robot_sim``.
The simulator is the evaluation's own environment (the same T1 model, ball,
blocker and scripted attacker, its position actuators the PD loop at the physics
rate, depth by ray casting), but nothing of the policy runs here: each control
step sends the robot's readings (joint encoders, IMU, odometry, depth image) with
configurable noise, latency and odometry drift, and applies the PD targets the
runtime sends back. Trials are judged and recorded exactly as `dribble eval`
records them (``trials.jsonl``), so `dribble report` reads the folder.
"""

from __future__ import annotations

import math
import socket
import sys
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import torch
import tyro

from dribblelab.arguments import COUNT, NON_NEGATIVE, OUTPUT_DIR, PORT, check_arguments
from dribblelab.checkpoints import file_sha256
from dribblelab.configs import EvalConfig
from dribblelab.console import captured_stdout
from dribblelab.errors import DribbleError
from dribblelab.eval.policies import Estimates
from dribblelab.eval.protocol import check_protocol, pending_trials, write_protocol
from dribblelab.eval.rollout import build_eval_env, run_trials
from dribblelab.eval.trials import RecordWriter
from dribblelab.files import OutputLock
from dribblelab.robot import wire
from dribblelab.robot.command import to_start_frame, yaw_of
from dribblelab.robots import t1
from dribblelab.spec import Condition
from dribblelab.tasks.dribble.env_cfg import DEPTH_SENSOR
from dribblelab.tasks.dribble.stages import EPISODE_LENGTH_S


@dataclass
class RobotSimConfig:
  """The simulated robot's side of `dribble robot --transport sim`."""

  out: Annotated[Path, OUTPUT_DIR]
  """Where the trial records go (trials.jsonl, protocol.json)."""
  onnx: Path
  """The policy the runtime runs (named in protocol.json by its sha256)."""
  conditions: tuple[Condition, ...] = ("no_obstacle",)
  first_seed: Annotated[int, NON_NEGATIVE] = 0
  seeds: Annotated[int, COUNT] = 1
  trials: Annotated[int, COUNT] = 10
  port: Annotated[int, PORT] = 0
  """TCP port on 127.0.0.1 (0: a free one, printed as 'PORT n' on stdout)."""
  latency_steps: Annotated[int, NON_NEGATIVE] = 0
  """Control steps between a reading and its delivery to the runtime."""
  joint_noise_rad: Annotated[float, NON_NEGATIVE] = 0.0
  joint_vel_noise: Annotated[float, NON_NEGATIVE] = 0.0
  gyro_noise: Annotated[float, NON_NEGATIVE] = 0.0
  depth_noise: Annotated[float, NON_NEGATIVE] = 0.0
  """Relative depth noise (std of a multiplicative error per pixel)."""
  odom_drift: Annotated[float, NON_NEGATIVE] = 1.0
  """Scale of the odometry's drift: 1 is a legged robot's (a 3% per-trial scale
  error on distance, a heading random walk of 0.02 rad/sqrt(s), 0.01 m/sqrt(s)
  of position noise), 0 perfect odometry."""
  seed: Annotated[int, NON_NEGATIVE] = 0
  """Seed of the noise and the drift."""
  clamp: bool = True
  """Whether the runtime clamps its targets (recorded: records of runs that
  differ here are not pooled)."""


class Odometry:
  """The pose a legged robot's odometry reports, in its start frame: the truth
  with a per-trial scale error on distance, a heading random walk and position
  noise that accumulates."""

  def __init__(self, drift: float, dt: float, rng: np.random.Generator) -> None:
    self.drift, self.dt, self.rng = drift, dt, rng

  def start(self, xy: np.ndarray, yaw: float) -> None:
    self.origin, self.origin_yaw = xy.copy(), yaw
    self.last = np.zeros(3)
    self.estimate = np.zeros(3)
    self.scale = 1.0 + self.drift * 0.03 * self.rng.standard_normal()

  def to_start_frame(self, xy: np.ndarray, yaw: float) -> np.ndarray:
    origin = np.array([*self.origin, self.origin_yaw])
    return to_start_frame(np.array([*xy, yaw]), origin)

  def read(self, xy: np.ndarray, yaw: float) -> np.ndarray:
    true = self.to_start_frame(xy, yaw)
    step = true - self.last
    self.last = true
    walk = self.drift * math.sqrt(self.dt)
    yaw_error = walk * 0.02 * self.rng.standard_normal()
    self.estimate[2] += step[2] + yaw_error
    # The step, seen in the robot's heading, turned by the heading error so far.
    error = self.estimate[2] - true[2]
    c, s = math.cos(error), math.sin(error)
    moved = self.scale * np.array(
      [c * step[0] - s * step[1], s * step[0] + c * step[1]]
    )
    self.estimate[:2] += moved + walk * 0.01 * self.rng.standard_normal(2)
    return self.estimate.copy()


class RemoteRobot:
  """An evaluation policy (``eval.rollout``'s protocol) whose actions come from a
  robot runtime over ``sock``: each step it sends the readings and applies the
  PD targets it gets back. One env."""

  kind = "deployable"

  def __init__(self, env, sock: socket.socket, cfg: RobotSimConfig) -> None:
    self.env, self.sock, self.cfg = env, sock, cfg
    self.rng = np.random.default_rng(cfg.seed)
    robot = env.scene["robot"]
    self.robot = robot
    index = {name: i for i, name in enumerate(robot.joint_names)}
    self.order = torch.tensor([index[n] for n in t1.ALL_JOINTS])
    self.body = [t1.ALL_JOINTS.index(n) for n in t1.BODY_JOINTS]
    self.head_joints = [t1.ALL_JOINTS.index(n) for n in t1.HEAD_JOINTS]
    self.default = robot.data.default_joint_pos[0, self.order].cpu().numpy()
    self.head = env.action_manager.get_term("head")
    self.odometry = Odometry(cfg.odom_drift, env.step_dt, self.rng)
    self.queue: deque = deque()
    self.announce = False
    self._estimates: Estimates | None = None

  def reset(self, env_ids: torch.Tensor) -> None:
    del env_ids
    self.announce = True  # sent with the first reading, once a trial runs here
    self.queue.clear()
    self._estimates = None

  def _pose(self) -> tuple[np.ndarray, float]:
    data = self.robot.data
    yaw = yaw_of(data.root_link_quat_w[0].cpu().numpy())
    return data.root_link_pos_w[0, :2].cpu().numpy().astype(np.float64), yaw

  def _episode(self) -> None:
    xy, yaw = self._pose()
    self.odometry.start(xy, yaw)
    term = self.env.command_manager.get_term("target")
    target = self.odometry.to_start_frame(term.target_w[0].cpu().numpy(), 0.0)[:2]
    meta = {
      "target_xy": target.tolist(),
      "speed_mps": float(term.ball_speed_command[0]),
      "label": "",
    }
    wire.send(self.sock, "episode", meta)

  def _reading(self) -> dict[str, np.ndarray]:
    data = self.robot.data
    cfg = self.cfg
    q = data.joint_pos[0, self.order].cpu().numpy().astype(np.float64)
    dq = data.joint_vel[0, self.order].cpu().numpy().astype(np.float64)
    gyro = self.env.scene[f"robot/{t1.SENSOR_GYRO}"].data[0].cpu().numpy()
    depth = self.env.scene[DEPTH_SENSOR].data.depth[0, ..., 0].cpu().numpy()
    xy, yaw = self._pose()
    rng = self.rng
    if cfg.depth_noise > 0:
      depth = depth * (1.0 + cfg.depth_noise * rng.standard_normal(depth.shape))
    return {
      "q": q + cfg.joint_noise_rad * rng.standard_normal(q.shape),
      "dq": dq + cfg.joint_vel_noise * rng.standard_normal(dq.shape),
      "gyro": gyro.astype(np.float64) + cfg.gyro_noise * rng.standard_normal(3),
      "quat_wxyz": data.root_link_quat_w[0].cpu().numpy().astype(np.float64),
      "odom_xy_yaw": self.odometry.read(xy, yaw),
      "depth_m": depth.astype(np.float32),
    }

  @torch.no_grad()
  def act(self, obs, in_view: torch.Tensor) -> torch.Tensor:
    del obs, in_view
    if self.announce:
      self._episode()
      self.announce = False
    self.queue.append(self._reading())
    while len(self.queue) > self.cfg.latency_steps + 1:
      self.queue.popleft()
    wire.send(self.sock, "state", arrays=self.queue[0])
    kind, _, reply = wire.receive(self.sock)
    q_now = self.robot.data.joint_pos[0, self.order].cpu().numpy()
    if kind == "damp":
      # The motors' damping mode: no stiffness; here the joints are held where
      # they are, the closest a position actuator comes.
      targets = q_now
      self._estimates = None
    elif kind == "command":
      targets = reply["q"]
      self._estimates = Estimates(
        *(
          torch.as_tensor(reply[k], dtype=torch.float32)[None]
          for k in ("ball_pos", "ball_vel", "obstacle_pos", "obstacle_vel")
        )
      )
    else:
      raise wire.WireError(f"unexpected message '{kind}' from the runtime")
    self.head.set_commanded(
      torch.as_tensor(targets[self.head_joints], dtype=torch.float32)[None]
    )
    action = (targets[self.body] - self.default[self.body]) / t1.ACTION_SCALE_RAD
    return torch.as_tensor(action, dtype=torch.float32)[None]

  def estimates(self) -> Estimates | None:
    return self._estimates


def serve(cfg: RobotSimConfig) -> Path:
  """Take the output folder, listen, take one runtime, play it every pending
  trial, write the records."""
  eval_cfg = EvalConfig(
    checkpoint=cfg.onnx,
    out=cfg.out,
    conditions=cfg.conditions,
    seeds=cfg.seeds,
    first_seed=cfg.first_seed,
    trials=cfg.trials,
    policy="deployable",
    out_of_view="none",
    num_envs=1,
    sim="mujoco",
  )
  transport = {
    k: getattr(cfg, k)
    for k in (
      "latency_steps",
      "joint_noise_rad",
      "joint_vel_noise",
      "gyro_noise",
      "depth_noise",
      "odom_drift",
      "seed",
      "clamp",
    )
  }
  identity = {
    "policy": "deployable",
    "sim": "mujoco",
    "checkpoint_sha256": file_sha256(cfg.onnx),
    "out_of_view": "none",
    "oracle": [],
    "horizon_s": EPISODE_LENGTH_S,
    "runtime": "dribblelab.robot, sim transport",
    "transport": transport,
  }
  with OutputLock(cfg.out, "--out"):
    # Refused before listening: the runtime then learns it from the exit, and no
    # record of another policy or another robot joins this folder's.
    check_protocol(cfg.out, identity)
    listener = socket.create_server(("127.0.0.1", cfg.port))
    print(f"PORT {listener.getsockname()[1]}", flush=True)
    listener.settimeout(600)
    sock, _ = listener.accept()
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    records = cfg.out / "trials.jsonl"
    for condition in cfg.conditions:
      pending = pending_trials(eval_cfg, condition, records)
      if not pending:
        continue
      with captured_stdout(verbose=False):
        env = build_eval_env(
          condition, 1, "cpu", vision=True, sim="mujoco", head_mode="commanded"
        )
      try:
        write_protocol(cfg.out, eval_cfg, identity, {"checkpoint": str(cfg.onnx)})
        observers = [RecordWriter(records, cfg.out / "trajectories", env.step_dt)]
        run_trials(env, RemoteRobot(env, sock, cfg), condition, pending, observers)
      finally:
        env.close()
    wire.send(sock, "done")
    sock.close()
    listener.close()
  return records


def main(argv: list[str] | None = None) -> int:
  cfg = tyro.cli(RobotSimConfig, args=argv)
  try:
    check_arguments(cfg)
    serve(cfg)
  except DribbleError as exc:
    print(f"dribble: error: {exc}", file=sys.stderr)
    return 2
  except (wire.WireError, OSError) as exc:
    # The runtime stopped (--max-steps, Ctrl-C, a fault on its side): the trials
    # finished so far are recorded; the one in progress is not.
    print(f"[robot-sim] runtime gone ({exc}); records so far kept", file=sys.stderr)
  return 0


if __name__ == "__main__":
  sys.exit(main())
