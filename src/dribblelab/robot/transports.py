"""How the runtime reaches a robot: Booster's SDK on a T1, or a simulated T1 in
another process over loopback. One small interface, two transports."""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from dribblelab.robot import wire
from dribblelab.robot.command import to_start_frame
from dribblelab.robot.state import JointCommand, RobotState


@dataclass
class Episode:
  """A new episode announced by the transport: the target in the robot's start
  frame and the commanded ball speed."""

  target_xy: np.ndarray
  speed_mps: float
  label: str = ""


class Transport(Protocol):
  """What the loop needs of a robot."""

  realtime: bool
  """True: the loop paces itself at the control rate (a real robot); False: the
  transport steps only when it is sent a command (a lock-step simulator)."""

  def start(self) -> None: ...

  def next(self) -> RobotState | Episode | None:
    """The next reading, a new episode, or None when the session is over."""
    ...

  def send(self, command: JointCommand, report: dict[str, np.ndarray]) -> None: ...

  def damp(self) -> None:
    """Hold every motor in damping (no stiffness): the state every fault ends in."""
    ...

  def close(self) -> None: ...


class SimTransport:
  """A simulated T1 in another process (``dribblelab.eval.robot_sim``), reached
  over a loopback TCP socket; the simulator steps once per command."""

  realtime = False

  def __init__(
    self, host: str, port: int, clock: Callable[[], float] = time.monotonic
  ) -> None:
    self.address = (host, port)
    self.clock = clock
    self.sock: socket.socket | None = None

  def start(self) -> None:
    self.sock = socket.create_connection(self.address, timeout=600)
    self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

  def next(self) -> RobotState | Episode | None:
    assert self.sock is not None, "start() first"
    kind, meta, arrays = wire.receive(self.sock)
    if kind == "done":
      return None
    if kind == "episode":
      return Episode(
        np.asarray(meta["target_xy"], dtype=np.float64),
        float(meta["speed_mps"]),
        str(meta.get("label", "")),
      )
    if kind != "state":
      raise wire.WireError(f"unexpected message '{kind}' from the simulator")
    return RobotState(
      stamp_s=self.clock(),
      q=arrays["q"],
      dq=arrays["dq"],
      gyro=arrays["gyro"],
      quat_wxyz=arrays["quat_wxyz"],
      odom_xy_yaw=arrays["odom_xy_yaw"],
      depth_m=arrays.get("depth_m"),
    )

  def send(self, command: JointCommand, report: dict[str, np.ndarray]) -> None:
    assert self.sock is not None
    wire.send(
      self.sock,
      "command",
      arrays={"q": command.q, "kp": command.kp, "kd": command.kd, **report},
    )

  def damp(self) -> None:
    """The simulated robot holds its joints where they are, without stiffness
    (the simulator's stand-in for the motors' damping mode)."""
    if self.sock is not None:
      wire.send(self.sock, "damp")

  def close(self) -> None:
    if self.sock is not None:
      self.sock.close()
      self.sock = None


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
  """(w, x, y, z) of intrinsic Z-Y-X (yaw, pitch, roll) angles, as the T1's IMU
  reports them."""
  cr, sr = math.cos(roll / 2), math.sin(roll / 2)
  cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
  cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
  return np.array(
    [
      cr * cp * cy + sr * sp * sy,
      sr * cp * cy - cr * sp * sy,
      cr * sp * cy + sr * cp * sy,
      cr * cp * sy - sr * sp * cy,
    ]
  )


def resize_nearest(image: np.ndarray, height: int, width: int) -> np.ndarray:
  """Nearest-pixel resize (depth must not be blended across edges)."""
  rows = (np.arange(height) + 0.5) * image.shape[0] / height
  cols = (np.arange(width) + 0.5) * image.shape[1] / width
  return image[rows.astype(int)[:, None], cols.astype(int)[None, :]]


class RealSenseDepth:
  """Depth from an Intel RealSense (the T1's head camera, a D455), in metres,
  resized to the policy's resolution. The stream's vertical field of view must
  match the sidecar's (58 deg: the D455's depth stream at 848x480)."""

  def __init__(self, height: int, width: int, stream=(848, 480, 30)) -> None:
    import pyrealsense2 as rs  # only on the robot

    self.rs, self.height, self.width = rs, height, width
    self.pipeline = rs.pipeline()
    config = rs.config()
    config.enable_stream(
      rs.stream.depth, stream[0], stream[1], rs.format.z16, stream[2]
    )
    profile = self.pipeline.start(config)
    self.scale = profile.get_device().first_depth_sensor().get_depth_scale()
    self.latest: np.ndarray | None = None
    self.stamp_s = -math.inf

  def read(self) -> tuple[float, np.ndarray | None]:
    """(when it arrived on the monotonic clock, the latest depth image in m)."""
    frames = self.pipeline.poll_for_frames()
    if frames:
      depth = frames.get_depth_frame()
      if depth:
        metres = np.asanyarray(depth.get_data()).astype(np.float32) * self.scale
        self.latest = resize_nearest(metres, self.height, self.width)
        self.stamp_s = time.monotonic()
    return self.stamp_s, self.latest

  def close(self) -> None:
    self.pipeline.stop()


class BoosterTransport:
  """A Booster T1 through Booster's SDK (DDS): custom mode on start, LowCmd per
  motor in the hardware order at the control rate, LowState, odometry and depth
  read as they arrive; damping mode on exit and on any fault."""

  realtime = True

  def __init__(
    self,
    iface: str,
    joint_count: int,
    depth: Any | None,
    dry_run: bool = False,
    clock: Callable[[], float] = time.monotonic,
  ) -> None:
    import booster_robotics_sdk_python as sdk  # only with this transport

    self.sdk, self.iface, self.depth, self.dry_run = sdk, iface, depth, dry_run
    if sdk.kJointCnt != joint_count:
      raise ValueError(
        f"the SDK drives {sdk.kJointCnt} joints, the policy's sidecar {joint_count}"
      )
    self.clock = clock
    self.lock = threading.Lock()
    self.low_state: tuple[float, Any] | None = None
    self.odom = np.zeros(3)
    self.odom_seen = False
    self.odom_origin = np.zeros(3)
    self.started = False

  def start(self) -> None:
    sdk = self.sdk
    sdk.ChannelFactory.Instance().Init(0, self.iface)
    self.state_sub = sdk.B1LowStateSubscriber(self._on_state)
    self.state_sub.InitChannel()
    self.odom_sub = sdk.B1OdometerStateSubscriber(self._on_odom)
    self.odom_sub.InitChannel()
    self.publisher = sdk.B1LowCmdPublisher()
    self.publisher.InitChannel()
    self.loco = sdk.B1LocoClient()
    self.loco.Init()
    self._wait_for_readings()
    with self.lock:
      self.odom_origin = self.odom.copy()  # the target is in this start frame
    if not self.dry_run:
      self.loco.ChangeMode(sdk.RobotMode.kCustom)
    self.started = True

  def _wait_for_readings(self, timeout_s: float = 10.0) -> None:
    """Before custom mode: a LowState, an odometry reading and a depth image, or
    a clear error (the robot is never switched into custom mode blind)."""
    deadline = self.clock() + timeout_s
    while self.clock() < deadline:
      with self.lock:
        have_state, have_odom = self.low_state is not None, self.odom_seen
      have_depth = self.depth is None or self.depth.read()[1] is not None
      if have_state and have_odom and have_depth:
        return
      time.sleep(0.02)
    missing = [
      name
      for name, ok in (
        ("LowState", self.low_state is not None),
        ("odometry", self.odom_seen),
        ("depth", self.depth is None or self.depth.latest is not None),
      )
      if not ok
    ]
    raise OSError(
      f"no {', '.join(missing)} from the robot within {timeout_s:.0f} s on "
      f"'{self.iface}': check the network interface and that the robot is on"
    )

  def _on_state(self, msg) -> None:
    with self.lock:
      self.low_state = (self.clock(), msg)

  def _on_odom(self, msg) -> None:
    with self.lock:
      self.odom = np.array([msg.x, msg.y, msg.theta])
      self.odom_seen = True

  def next(self) -> RobotState | Episode | None:
    with self.lock:
      reading, odom = self.low_state, self.odom.copy()
    if reading is None:
      return RobotState(
        stamp_s=-math.inf,
        q=np.zeros(23),
        dq=np.zeros(23),
        gyro=np.zeros(3),
        quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]),
        odom_xy_yaw=odom,
        depth_m=None,
      )  # no LowState yet: the loop's staleness check ends it in damping
    stamp, msg = reading
    motors = msg.motor_state_serial
    imu = msg.imu_state
    depth_stamp, depth = (stamp, None) if self.depth is None else self.depth.read()
    return RobotState(
      # The older of the two readings: a frozen camera is stale state too.
      stamp_s=min(stamp, depth_stamp),
      q=np.array([m.q for m in motors]),
      dq=np.array([m.dq for m in motors]),
      gyro=np.array(imu.gyro),
      quat_wxyz=quat_from_rpy(*imu.rpy),
      odom_xy_yaw=to_start_frame(odom, self.odom_origin),
      depth_m=depth,
    )

  def low_cmd(self, command: JointCommand):
    """The SDK's LowCmd for ``command``, motor i = joint i of the sidecar's order."""
    sdk = self.sdk
    cmd = sdk.LowCmd()
    cmd.cmd_type = sdk.LowCmdType.SERIAL
    motors = [sdk.MotorCmd() for _ in range(len(command.q))]
    for i, motor in enumerate(motors):
      motor.q, motor.dq, motor.tau = (
        float(command.q[i]),
        float(command.dq[i]),
        float(command.tau[i]),
      )
      motor.kp, motor.kd, motor.weight = float(command.kp[i]), float(command.kd[i]), 1.0
    cmd.motor_cmd = motors
    return cmd

  def send(self, command: JointCommand, report: dict[str, np.ndarray]) -> None:
    del report
    if not self.dry_run:
      self.publisher.Write(self.low_cmd(command))

  def damp(self) -> None:
    if self.started and not self.dry_run:
      self.loco.ChangeMode(self.sdk.RobotMode.kDamping)

  def close(self) -> None:
    self.damp()
    if self.depth is not None:
      self.depth.close()
