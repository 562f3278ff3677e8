"""The 50 Hz loop: read the robot, build the observation, run the network, aim the
head, send PD targets; any fault ends in damping.

Everything that depends on the trained policy comes from its sidecar; everything
that depends on the robot comes through a :class:`~dribblelab.robot.transports.Transport`.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import onnxruntime as ort

from dribblelab.robot.command import TargetTracker
from dribblelab.robot.head import HeadLaw
from dribblelab.robot.observation import preprocess_depth, proprio, tilt_rad
from dribblelab.robot.sidecar import Sidecar
from dribblelab.robot.state import JointCommand, RobotState

log = logging.getLogger("dribblelab.robot")


class Fault(RuntimeError):
  """A condition the robot must not act on: the loop damps and stops."""


@dataclass
class StepInfo:
  """What one control step computed (for logs and dry runs)."""

  command: JointCommand
  ball_command_b: np.ndarray
  ball_pos_b: np.ndarray
  ball_visible: float
  outputs: dict[str, np.ndarray]
  clamped: int


class PolicySession:
  """The exported network on onnxruntime, with its recurrent state."""

  def __init__(self, onnx_path: Path, sidecar: Sidecar, threads: int = 1) -> None:
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    self.session = ort.InferenceSession(
      str(onnx_path), options, providers=["CPUExecutionProvider"]
    )
    names = tuple(i.name for i in self.session.get_inputs())
    if names != sidecar.onnx_inputs:
      raise ValueError(
        f"{onnx_path} takes {names}, its sidecar says {sidecar.onnx_inputs}: "
        "use the sidecar exported with this network."
      )
    self.outputs = sidecar.onnx_outputs
    self.hidden_dim = sidecar.hidden_dim
    self.reset()

  def reset(self) -> None:
    self.hidden = np.zeros((1, self.hidden_dim), dtype=np.float32)

  def run(
    self, proprio: np.ndarray, head_joint_pos: np.ndarray, depth: np.ndarray
  ) -> dict[str, np.ndarray]:
    values = self.session.run(
      list(self.outputs),
      {
        "proprio": proprio.astype(np.float32),
        "head_joint_pos": head_joint_pos.astype(np.float32)[None],
        "depth": depth.astype(np.float32),
        "hidden": self.hidden,
      },
    )
    out = dict(zip(self.outputs, values, strict=True))
    self.hidden = out["hidden_out"]
    return out


@dataclass
class Runtime:
  """One robot, one policy: :meth:`step` turns a reading into PD targets."""

  sidecar: Sidecar
  session: PolicySession
  tracker: TargetTracker
  clock: object = time.monotonic
  clamp: bool = True
  """Clamp every target into its joint's range (turn off only in simulation, to
  measure what the clamp changes)."""
  last_action: np.ndarray = field(init=False)
  gait_phase: float = field(init=False, default=0.0)
  head: HeadLaw = field(init=False)

  def __post_init__(self) -> None:
    side = self.sidecar
    self.head = HeadLaw(side.head, side.head.low, side.head.high)
    self.reset()

  def reset(self) -> None:
    """A new episode: zero recurrent state, last action and gait clock, the head
    at its reset pose."""
    self.session.reset()
    self.last_action = np.zeros(len(self.sidecar.action_index), dtype=np.float32)
    self.gait_phase = 0.0
    self.head.reset()

  def check(self, state: RobotState) -> None:
    """Raise :class:`Fault` for a reading the robot must not act on."""
    side = self.sidecar
    age = self.clock() - state.stamp_s
    if age > side.stale_state_periods * side.period_s:
      raise Fault(
        f"robot state is {age * 1e3:.0f} ms old (limit "
        f"{side.stale_state_periods} periods, {side.stale_state_periods * side.period_s * 1e3:.0f} ms)"
      )
    for name in ("q", "dq", "gyro", "quat_wxyz", "odom_xy_yaw"):
      if not np.all(np.isfinite(getattr(state, name))):
        raise Fault(f"robot state '{name}' holds NaN or inf")
    tilt = tilt_rad(state.quat_wxyz)
    if tilt > side.max_tilt_rad:
      raise Fault(
        f"trunk tilted {np.degrees(tilt):.0f} deg, past the fall threshold "
        f"{np.degrees(side.max_tilt_rad):.0f} deg"
      )
    if state.depth_m is None:
      raise Fault("no depth image in the robot state")

  def step(self, state: RobotState) -> StepInfo:
    """One control period: check, observe, act. Raises :class:`Fault`."""
    self.check(state)
    side = self.sidecar
    ball_command = self.tracker.command(state.quat_wxyz, state.odom_xy_yaw)
    obs = proprio(side, state, self.last_action, self.gait_phase, ball_command)
    out = self.session.run(
      obs, state.q[side.head_index], preprocess_depth(state.depth_m, side.depth)
    )
    for name in ("action", "hidden_out", "ball_pos", "ball_visible"):
      if not np.all(np.isfinite(out[name])):
        raise Fault(f"the network's '{name}' holds NaN or inf")
    action = out["action"][0]
    ball_pos = out["ball_pos"][0].astype(np.float64)
    visible = float(out["ball_visible"][0, 0])
    # Placed in the start frame with this reading's pose, the one it was seen from.
    self.tracker.update_ball(ball_pos, state.quat_wxyz, state.odom_xy_yaw)
    head = self.head.step(ball_pos, visible > 0.5, side.period_s)
    target = side.default_pos.copy()
    target[side.action_index] += side.action_scale * action
    target[side.head_index] = head
    clipped = np.clip(target, side.limits[:, 0], side.limits[:, 1])
    clamped = int(np.sum(clipped != target))
    if not self.clamp:
      clipped = target
    if clamped:
      log.debug("%d joint targets clamped into their limits", clamped)
    self.last_action = action.astype(np.float32)
    self.gait_phase = (self.gait_phase + side.period_s / side.gait_period_s) % 1.0
    command = JointCommand(
      q=clipped,
      dq=np.zeros_like(clipped),
      kp=side.kp.copy(),
      kd=side.kd.copy(),
      tau=np.zeros_like(clipped),
    )
    return StepInfo(command, ball_command, ball_pos, visible, out, clamped)
