"""Every reward term of ``mdp/rewards.py`` on small hand-built states.

Mock envs as mjlab tests its rewards: only the tensors a term reads, batch 2-4 on
the CPU, no simulation. Each expected value is worked out by hand in a comment.
Parameters are the ones ``env_cfg._rewards()`` and ``make_walk_env_cfg`` configure.
"""

from __future__ import annotations

import functools
import inspect
import math
from types import SimpleNamespace

import pytest
import torch
from mjlab.managers.reward_manager import RewardTermCfg
from mjlab.managers.scene_entity_config import SceneEntityCfg
from mjlab.utils.lab_api.math import quat_from_euler_xyz

from dribblelab.tasks.dribble.mdp import metrics, rewards
from dribblelab.tasks.dribble.mdp.commands import GaitCommand
from dribblelab.tasks.dribble.stages import SUCCESS_RADIUS

STEP_DT = 0.02
FEET = SceneEntityCfg("robot", site_ids=[1, 2])
"""The mock robot's sites are (imu, left foot, right foot): a term that ignores
``asset_cfg.site_ids`` reads the imu decoy and fails."""
DEG = math.pi / 180.0


def _quat(yaw_deg: list[float], pitch_deg: list[float] | None = None) -> torch.Tensor:
  """(w, x, y, z) [B, 4] of the given yaws (and pitches), in degrees."""
  yaw = torch.tensor(yaw_deg) * DEG
  pitch = torch.zeros_like(yaw) if pitch_deg is None else torch.tensor(pitch_deg) * DEG
  return quat_from_euler_xyz(torch.zeros_like(yaw), pitch, yaw)


def _xyz(rows: list[tuple[float, ...]], z: float = 0.0) -> torch.Tensor:
  """[B, 3] from planar (x, y) rows, or full (x, y, z) rows."""
  return torch.tensor([row if len(row) == 3 else (*row, z) for row in rows])


class _ContactSensor:
  """A contact sensor's ``data.found`` [B, N] and the landings that
  ``compute_first_contact`` reports."""

  def __init__(self, found: list[list[int]]) -> None:
    self.data = SimpleNamespace(found=torch.tensor(found))
    self.landed = torch.zeros_like(self.data.found, dtype=torch.bool)
    self.asked_dt: list[float] = []

  def compute_first_contact(self, dt: float) -> torch.Tensor:
    self.asked_dt.append(dt)
    return self.landed


class _MockEnv:
  """A robot (trunk, three sites), a ball, the target and gait terms, a walking
  command: all at rest at the origin until a test places them."""

  def __init__(self, num_envs: int) -> None:
    n = num_envs
    self.num_envs, self.device, self.step_dt = n, "cpu", STEP_DT
    self.robot = SimpleNamespace(
      data=SimpleNamespace(
        root_link_pos_w=torch.zeros(n, 3),
        root_link_quat_w=_quat([0.0] * n),
        site_pos_w=torch.zeros(n, 3, 3),
        site_lin_vel_w=torch.zeros(n, 3, 3),
      )
    )
    self.ball = SimpleNamespace(
      data=SimpleNamespace(
        root_link_pos_w=torch.zeros(n, 3), root_link_lin_vel_w=torch.zeros(n, 3)
      )
    )
    self.scene: dict[str, object] = {"robot": self.robot, "ball": self.ball}
    self.target = SimpleNamespace(
      target_w=torch.zeros(n, 2), ball_cmd_w=torch.zeros(n, 2)
    )
    # The real gait mask, on a hand-set phase.
    self.gait = SimpleNamespace(phase=torch.zeros(n))
    self.gait.swing_mask = functools.partial(GaitCommand.swing_mask, self.gait)
    self.gait.swing_arc = functools.partial(GaitCommand.swing_arc, self.gait)
    self.commands = {"walk": torch.zeros(n, 3)}
    terms = {"target": self.target, "gait": self.gait}
    self.command_manager = SimpleNamespace(
      get_term=terms.__getitem__, get_command=self.commands.__getitem__
    )

  def add_sensor(self, name: str, found: list[list[int]]) -> _ContactSensor:
    sensor = _ContactSensor(found)
    self.scene[name] = sensor
    return sensor


def _build(term_cls, env: _MockEnv, **params):
  """A class term built once with its config, as mjlab's reward manager builds it."""
  return term_cls(cfg=RewardTermCfg(func=term_cls, weight=1.0, params=params), env=env)


def _close(actual: torch.Tensor, expected: list[float], atol: float = 1e-5) -> None:
  torch.testing.assert_close(actual, torch.tensor(expected), atol=atol, rtol=1e-5)


# Ball tracking.


def test_ball_velocity_tracking_is_one_when_perfect_and_gaussian_in_the_error():
  env = _MockEnv(3)
  env.target.ball_cmd_w = torch.tensor([[0.5, 0.0], [0.5, 0.0], [0.5, 0.0]])
  # env 2 bounces: the vertical 3 m/s is not tracked.
  env.ball.data.root_link_lin_vel_w = _xyz([(0.5, 0.0), (0.3, 0.4), (0.5, 0.0, 3.0)])
  # env 1: error (-0.2, 0.4), |e|^2 = 0.04 + 0.16 = 0.2, std^2 = 0.25.
  _close(rewards.ball_velocity_tracking(env, std=0.5), [1.0, math.exp(-0.8), 1.0])


def test_the_detour_variant_pays_for_the_bent_command_while_blocked():
  env = _MockEnv(2)
  env.target.ball_cmd_w = torch.tensor([[0.6, 0.0], [0.6, 0.0]])
  env.target.target_w = torch.tensor([[4.0, 0.0], [4.0, 0.0]])
  # env 0: a blocker 1.5 m ahead, 0.2 m left of the line; env 1: none.
  env.target.obstacle_xy_w = torch.tensor([[1.5, 0.2], [1.5, 0.2]])
  env.target.obstacle_present = torch.tensor([True, False])
  way = torch.tensor([1.5, -0.7])
  bent = 0.6 * way / way.norm()
  env.ball.data.root_link_lin_vel_w = _xyz([tuple(bent.tolist()), (0.6, 0.0)])
  # Rolling the bent way earns the full reward where it is blocked, and the
  # straight way where nothing blocks; the paper's form pays straight only.
  _close(rewards.ball_velocity_tracking(env, std=0.5, detour_clearance=0.9), [1.0, 1.0])
  straight_error = float(((bent - torch.tensor([0.6, 0.0])) ** 2).sum())
  _close(
    rewards.ball_velocity_tracking(env, std=0.5),
    [math.exp(-straight_error / 0.25), 1.0],
  )


def test_obstacle_proximity_ramps_to_one_at_touching():
  env = _MockEnv(3)
  env.target.obstacle_xy_w = torch.tensor([[1.0, 0.0], [0.6, 0.0], [0.3, 0.0]])
  env.target.obstacle_present = torch.tensor([True, True, True])
  # Robot centres at distance 1.0 (outside outer 0.97), 0.6, 0.3 (inside inner 0.47).
  inner, outer = 0.47, 0.97
  _close(
    rewards.obstacle_proximity(env, "robot", inner=inner, outer=outer),
    [0.0, (outer - 0.6) / (outer - inner), 1.0],
  )


def test_ball_speed_tracking_ignores_direction():
  env = _MockEnv(3)
  env.target.ball_cmd_w = torch.tensor([[0.5, 0.0], [0.5, 0.0], [0.0, 0.0]])
  env.ball.data.root_link_lin_vel_w = _xyz([(0.0, 0.5), (0.6, 0.8), (0.2, 0.0)])
  # env 0: 0.5 m/s sideways for 0.5 m/s ahead -> speeds equal -> 1.
  # env 1: |v| = 1.0 for 0.5 -> exp(-0.5^2 / 0.3^2) = exp(-0.25 / 0.09).
  # env 2: |v| = 0.2 for a zero command -> exp(-0.04 / 0.09).
  expected = [1.0, math.exp(-0.25 / 0.09), math.exp(-0.04 / 0.09)]
  _close(rewards.ball_speed_tracking(env, std=0.3), expected)


def test_ball_heading_tracking_pays_the_angle_only_while_the_ball_moves():
  env = _MockEnv(4)
  env.target.ball_cmd_w = torch.tensor([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
  env.ball.data.root_link_lin_vel_w = _xyz(
    [(0.5, 0.0), (0.0, 0.5), (0.09, 0.0), (0.5, 0.0)]
  )
  # env 0: aligned -> 1. env 1: 90 deg off -> exp(-(pi/2)^2 / 0.5^2).
  # env 2: aligned but 0.09 m/s < MOVING_BALL_SPEED (0.1): heading undefined -> 0.
  # env 3: zero command (ball at the target): nothing to track -> 0.
  expected = [1.0, math.exp(-((math.pi / 2) ** 2) / 0.25), 0.0, 0.0]
  _close(rewards.ball_heading_tracking(env, std=0.5), expected)


def test_ball_heading_tracking_wraps_the_angle_across_pi():
  env = _MockEnv(2)
  # env 0: ball at +170 deg, command at -170 deg; env 1 the mirror image. Either
  # way 20 deg apart, not 340: exp(-(20 deg)^2 / 0.5^2).
  ball = torch.tensor([170.0, -170.0]) * DEG
  env.ball.data.root_link_lin_vel_w = _xyz(
    [(0.5 * math.cos(a), 0.5 * math.sin(a)) for a in ball.tolist()]
  )
  env.target.ball_cmd_w = torch.stack([torch.cos(-ball), torch.sin(-ball)], dim=-1)
  wrapped = math.exp(-((20.0 * DEG) ** 2) / 0.25)
  _close(rewards.ball_heading_tracking(env, std=0.5), [wrapped, wrapped])


def test_ball_speed_just_above_the_moving_threshold_is_rewarded():
  env = _MockEnv(1)
  env.target.ball_cmd_w = torch.tensor([[0.5, 0.0]])
  env.ball.data.root_link_lin_vel_w = _xyz([(0.11, 0.0)])
  assert rewards.MOVING_BALL_SPEED == pytest.approx(0.1)
  _close(rewards.ball_heading_tracking(env, std=0.5), [1.0])


# Robot toward the ball.


def test_robot_ball_yaw_reads_the_error_in_the_heading_frame():
  env = _MockEnv(4)
  # env 0: yaw 0 at (1, 1), ball at (2, 1): dead ahead -> 1.
  # env 1: yaw 90 deg, ball at world (0, 2) -> heading frame (2, 0): ahead -> 1.
  # env 2: yaw 90 deg, ball at world (1, 0) -> heading frame
  #   (cos90*1 + sin90*0, -sin90*1 + cos90*0) = (0, -1): to the right, -pi/2.
  # env 3: pitched 45 deg nose-down, yaw 0, ball at (1, 1): the heading frame
  #   gives 45 deg; the tilted trunk frame would give atan2(1, cos45) = 54.7 deg.
  env.robot.data.root_link_pos_w = _xyz([(1.0, 1.0), (0, 0), (0, 0), (0, 0)], z=0.7)
  env.robot.data.root_link_quat_w = _quat([0.0, 90.0, 90.0, 0.0], [0, 0, 0, 45.0])
  env.ball.data.root_link_pos_w = _xyz([(2.0, 1.0), (0, 2.0), (1.0, 0), (1.0, 1.0)])
  std2 = 0.6**2
  expected = [
    1.0,
    1.0,
    math.exp(-((math.pi / 2) ** 2) / std2),
    math.exp(-((math.pi / 4) ** 2) / std2),
  ]
  _close(rewards.robot_ball_yaw(env, std=0.6), expected)


def test_robot_ball_distance_pays_the_approach_beyond_reach_only():
  env = _MockEnv(3)
  term = _build(rewards.robot_ball_distance, env, scale=50.0, reach=0.5)

  def step(ball_x: list[float]) -> torch.Tensor:
    # The ball sits on the ground (z 0.11), the trunk at 0.7: distance is planar.
    env.ball.data.root_link_pos_w = _xyz([(x, 0.0) for x in ball_x], z=0.11)
    return term(env, scale=50.0, reach=0.5)

  # First step of the episode: nothing, whatever the distance.
  _close(step([2.0, 0.4, 0.6]), [0.0, 0.0, 0.0])
  # env 0: beyond reach 1.5 -> 1.49: 50 * 0.01 / 0.02 = 25.
  # env 1: 0.4 -> 0.3, inside reach throughout: phi flat -> 0.
  # env 2: 0.6 -> 0.45: only the 0.1 m beyond reach pays, 50 * 0.1 / 0.02 = 250.
  _close(step([1.99, 0.3, 0.45]), [25.0, 0.0, 250.0], atol=1e-3)
  # env 0 backs off 1.49 -> 1.51: 50 * -0.02 / 0.02 = -50; envs 1, 2 inside: 0.
  _close(step([2.01, 0.4, 0.45]), [-50.0, 0.0, 0.0], atol=1e-3)


def test_robot_ball_distance_pays_the_robot_walking_too_and_resets():
  env = _MockEnv(2)
  term = _build(rewards.robot_ball_distance, env, scale=50.0, reach=0.5)
  env.ball.data.root_link_pos_w = _xyz([(3.0, 4.0), (0.0, 2.0)])
  term(env, scale=50.0, reach=0.5)  # d = 5 and 2.
  # env 0 walks 0.03 m along the diagonal to (0.018, 0.024): d 5 -> 4.97,
  #   50 * 0.03 / 0.02 = 75. env 1 stands: 0.
  env.robot.data.root_link_pos_w = _xyz([(0.018, 0.024), (0.0, 0.0)])
  _close(term(env, scale=50.0, reach=0.5), [75.0, 0.0], atol=1e-2)
  # After a reset of every env (env_ids None) the 4 m jump of env 1 pays nothing.
  term.reset()
  env.ball.data.root_link_pos_w = _xyz([(3.0, 4.0), (0.0, 6.0)])
  _close(term(env, scale=50.0, reach=0.5), [0.0, 0.0])


def test_ball_target_progress_sign_and_first_step_after_reset():
  env = _MockEnv(2)
  env.target.target_w = torch.tensor([[5.0, 0.0], [5.0, 0.0]])
  term = _build(rewards.ball_target_progress, env)

  def step(ball_x: list[float]) -> torch.Tensor:
    env.ball.data.root_link_pos_w = _xyz([(x, 0.0) for x in ball_x], z=0.11)
    return term(env)

  _close(step([1.0, 2.0]), [0.0, 0.0])  # d = 4, 3: the first step earns nothing.
  # env 0: 4 -> 3.99, (4 - 3.99) / 0.02 = +0.5. env 1 away: 3 -> 3.01, -0.5.
  _close(step([1.01, 1.99]), [0.5, -0.5], atol=1e-4)
  # env 1 resets into a new scene 8 m from the target: the jump 3.01 -> 8 is not
  # progress (-249.5 if it were); env 0 keeps going: 3.99 -> 3.98, +0.5.
  term.reset(env_ids=torch.tensor([1]))
  _close(step([1.02, -3.0]), [0.5, 0.0], atol=1e-4)
  # Next step env 1 counts again: 8 -> 7.98, +1.0.
  _close(step([1.03, -2.98]), [0.5, 1.0], atol=1e-4)


def test_ball_target_progress_is_planar():
  env = _MockEnv(1)
  env.target.target_w = torch.tensor([[0.0, 0.0]])
  term = _build(rewards.ball_target_progress, env)
  env.ball.data.root_link_pos_w = _xyz([(3.0, 4.0, 0.11)])
  term(env)  # d = 5
  # (2.4, 3.2) -> d = 4, one metre closer though the ball jumps 1 m up:
  # (5 - 4) / 0.02 = 50.
  env.ball.data.root_link_pos_w = _xyz([(2.4, 3.2, 1.11)])
  _close(term(env), [50.0], atol=1e-3)


def test_ball_target_reached_exactly_at_the_radius():
  assert SUCCESS_RADIUS == 0.75
  env = _MockEnv(3)
  env.target.target_w = torch.tensor([[1.0, 2.0]] * 3)
  # env 0: 1.75 - 1 = 0.75 exactly (representable in float32) -> reached.
  # env 1: 0.76 away -> not. env 2: (0.3, 0.4) away = 0.5 -> reached.
  env.ball.data.root_link_pos_w = _xyz([(1.75, 2.0), (1.0, 2.76), (1.3, 2.4)], z=0.11)
  _close(rewards.ball_target_reached(env), [1.0, 0.0, 1.0])


# Gait.


def _gait_env() -> _MockEnv:
  """env 0 phase 0.25: sin = 1, the left foot swings. env 1 phase 0.75: sin = -1,
  the right foot swings. env 2 phase 0: sin = 0, both feet stand."""
  env = _MockEnv(3)
  env.gait.phase = torch.tensor([0.25, 0.75, 0.0])
  # (left, right) contact counts: 2 contacts count as one foot on the ground.
  env.add_sensor("feet_ground_contact", [[0, 1], [0, 2], [1, 1]])
  return env


def test_swing_phase_pays_for_following_the_clocks_arc():
  env = _gait_env()
  # Sites are (imu, left, right). env 0 (phase 0.25): the left foot is at mid-swing,
  # h_ref = 0.08; it is at 0.08 -> exp(0) = 1. The right foot stands: not counted.
  # env 1 (phase 0.75): the right foot should be at 0.08 but is on the ground ->
  # exp(-(0.08 / 0.05)^2) = exp(-2.56); the left is lifted but should stand.
  # env 2 (phase 0): sin = 0, nobody swings -> 0.
  env.robot.data.site_pos_w[:, 0, 2] = 1.0  # the imu decoy
  env.robot.data.site_pos_w[0, 1, 2] = 0.08
  env.robot.data.site_pos_w[1, 1, 2] = 0.05
  swing = rewards.swing_phase(
    env, command_name="gait", swing_height=0.08, std=0.05, asset_cfg=FEET
  )
  _close(swing, [1.0, math.exp(-2.56), 0.0])
  # Early in the swing (phase 1/12: progress 1/6, h_ref = 0.08 sin(pi/6) = 0.04)
  # a foot at 0.02 earns exp(-(0.02 / 0.05)^2) = exp(-0.16).
  env.gait.phase = torch.tensor([1.0 / 12.0, 1.0 / 12.0, 1.0 / 12.0])
  env.robot.data.site_pos_w[:, 1, 2] = torch.tensor([0.02, 0.04, 0.0])
  swing = rewards.swing_phase(
    env, command_name="gait", swing_height=0.08, std=0.05, asset_cfg=FEET
  )
  _close(swing, [math.exp(-0.16), 1.0, math.exp(-0.64)])


def test_stance_phase_counts_feet_on_the_ground_that_should_stand():
  env = _gait_env()
  # env 0: right should stand and is down -> 1.
  # env 1: left should stand but is up; right is down but should swing -> 0.
  # env 2: both should stand and both are down -> 2.
  stance = rewards.stance_phase(
    env, sensor_name="feet_ground_contact", command_name="gait"
  )
  _close(stance, [1.0, 0.0, 2.0])


def test_feet_distance_inside_below_and_above_the_band():
  env = _MockEnv(3)
  env.robot.data.root_link_quat_w = _quat([0.0, 0.0, 90.0])
  # Sites (imu, left, right); the imu decoy is far from both feet.
  env.robot.data.site_pos_w = torch.tensor(
    [
      # Lateral 0.2 inside [0.16, 0.35]; the left foot 0.4 ahead does not count.
      [[5.0, 5.0, 1.0], [0.3, 0.1, 0.05], [-0.1, -0.1, 0.0]],
      # Lateral 0.1: 0.16 - 0.1 = 0.06 too narrow.
      [[5.0, 5.0, 1.0], [0.0, 0.05, 0.0], [0.0, -0.05, 0.0]],
      # Yaw 90 deg, left - right = (-0.4, 0) world -> heading frame
      # (0, -(-0.4)) = (0, 0.4): lateral 0.4, 0.4 - 0.35 = 0.05 too wide.
      # (In the world frame the y gap is 0, which would read 0.16.)
      [[5.0, 5.0, 1.0], [-0.2, 0.0, 0.0], [0.2, 0.0, 0.0]],
    ]
  )
  cost = rewards.feet_distance(
    env, min_distance=0.16, max_distance=0.35, asset_cfg=FEET
  )
  _close(cost, [0.0, 0.06, 0.05])


def test_contact_indicator_is_one_for_any_contact_not_a_count():
  env = _MockEnv(3)
  env.add_sensor("nonfoot_ball_contact", [[0, 0, 0], [0, 1, 0], [3, 0, 1]])
  _close(
    rewards.contact_indicator(env, sensor_name="nonfoot_ball_contact"),
    [0.0, 1.0, 1.0],
  )


def test_foot_slip_counts_only_feet_in_contact():
  env = _MockEnv(3)
  env.add_sensor("feet_ground_contact", [[1, 0], [1, 1], [0, 0]])
  env.robot.data.site_lin_vel_w = torch.tensor(
    [
      # The imu decoy moves fast in every env.
      # env 0: left down at (0.3, 0.4, 5): 0.09 + 0.16 = 0.25, z ignored; right
      # in the air, fast, ignored.
      [[9.0, 9.0, 9.0], [0.3, 0.4, 5.0], [1.0, 1.0, 0.0]],
      # env 1: both down: 0.1^2 + 0.2^2 = 0.05.
      [[9.0, 9.0, 9.0], [0.1, 0.0, 0.0], [0.0, 0.2, 0.0]],
      # env 2: both in the air -> 0.
      [[9.0, 9.0, 9.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]],
    ]
  )
  cost = rewards.foot_slip(env, sensor_name="feet_ground_contact", asset_cfg=FEET)
  _close(cost, [0.25, 0.05, 0.0])


class _Swing:
  """Drives foot_swing_height step by step on a two-env mock."""

  def __init__(self) -> None:
    self.env = _MockEnv(2)
    self.sensor = self.env.add_sensor("feet_ground_contact", [[1, 1], [1, 1]])
    self.term = _build(
      rewards.foot_swing_height,
      self.env,
      sensor_name="feet_ground_contact",
      target_height=0.08,
      asset_cfg=FEET,
    )

  def step(
    self,
    heights: list[list[float]],
    found: list[list[int]],
    landed: list[list[bool]] | None = None,
  ) -> torch.Tensor:
    """Sole heights [B, 2] (left, right), contacts and landings of this step."""
    self.env.robot.data.site_pos_w[:, 1:, 2] = torch.tensor(heights)
    self.env.robot.data.site_pos_w[:, 0, 2] = 1.0  # the imu: never a foot's peak
    self.sensor.data.found = torch.tensor(found)
    self.sensor.landed = torch.tensor(landed or [[False, False], [False, False]])
    return self.term(
      self.env, sensor_name="feet_ground_contact", target_height=0.08, asset_cfg=FEET
    )


def test_foot_swing_height_costs_the_peak_at_landing_then_forgets_it():
  swing = _Swing()
  # env 0's left foot swings 0.05 -> 0.10 -> 0.07 (peak 0.10); env 1's right foot
  # swings to 0.04. No landing yet: no cost.
  _close(swing.step([[0.05, 0.0], [0.0, 0.02]], [[0, 1], [1, 0]]), [0.0, 0.0])
  _close(swing.step([[0.10, 0.0], [0.0, 0.04]], [[0, 1], [1, 0]]), [0.0, 0.0])
  _close(swing.step([[0.07, 0.0], [0.0, 0.03]], [[0, 1], [1, 0]]), [0.0, 0.0])
  assert swing.sensor.asked_dt[-1] == pytest.approx(STEP_DT)
  # Both land: env 0 (0.10 / 0.08 - 1)^2 = 0.25^2 = 0.0625;
  # env 1 (0.04 / 0.08 - 1)^2 = 0.5^2 = 0.25.
  landing = swing.step(
    [[0.0, 0.0], [0.0, 0.0]], [[1, 1], [1, 1]], [[True, False], [False, True]]
  )
  _close(landing, [0.0625, 0.25])
  # env 0's left foot scuffs at 0.02 and lands: (0.02 / 0.08 - 1)^2 = 0.5625.
  # Had the 0.10 peak been kept it would cost 0.0625 again.
  swing.step([[0.02, 0.0], [0.0, 0.0]], [[0, 1], [1, 1]])
  landing = swing.step(
    [[0.0, 0.0], [0.0, 0.0]], [[1, 1], [1, 1]], [[True, False], [False, False]]
  )
  _close(landing, [0.5625, 0.0])


def test_foot_swing_height_holds_the_peak_only_in_the_air_and_resets():
  swing = _Swing()
  # env 0: the left foot in the air at 0.16; env 1: the right foot at 0.16.
  swing.step([[0.16, 0.0], [0.0, 0.16]], [[0, 1], [1, 0]])
  # env 1's left foot reads 0.30 while in contact (a kerb, a stuck site): that is
  # no swing and must not set its peak.
  swing.step([[0.05, 0.0], [0.30, 0.05]], [[0, 1], [1, 0]])
  # env 0 resets mid-swing: its 0.16 peak is dropped; env 1 keeps its own.
  swing.term.reset(env_ids=torch.tensor([0]))
  swing.step([[0.04, 0.0], [0.04, 0.05]], [[0, 1], [0, 0]])
  landing = swing.step(
    [[0.0, 0.0], [0.0, 0.0]], [[1, 1], [1, 1]], [[True, False], [True, True]]
  )
  # env 0 left: peak 0.04 since the reset, (0.04 / 0.08 - 1)^2 = 0.25 (the old
  #   0.16 peak would give (2 - 1)^2 = 1).
  # env 1 left: peak 0.04 in the air -> 0.25 (0.30 would give 2.75^2 = 7.5625);
  #   right: peak 0.16 -> (2 - 1)^2 = 1. Sum 1.25.
  _close(landing, [0.25, 1.25])


# Walking task.


def test_face_command_direction_for_moving_and_standing_commands():
  env = _MockEnv(5)
  # The walk command is mjlab's base-frame (vx, vy, wz).
  env.commands["walk"] = torch.tensor(
    [
      [0.5, 0.0, 0.0],  # ahead -> 1
      [0.0, 0.5, 0.0],  # to the left: exp(-(pi/2)^2 / 0.36)
      [-0.5, 0.0, 0.0],  # behind: exp(-pi^2 / 0.36)
      [0.0, 0.0, 0.0],  # standing -> 1 for any heading
      [0.05, 0.05, 0.3],  # |v| = 0.071 < 0.1: standing, though 45 deg off -> 1
    ]
  )
  std2 = 0.6**2
  expected = [
    1.0,
    math.exp(-((math.pi / 2) ** 2) / std2),
    math.exp(-(math.pi**2) / std2),
    1.0,
    1.0,
  ]
  _close(rewards.face_command_direction(env, command_name="walk", std=0.6), expected)


def test_ball_toward_obstacle_pays_for_a_ball_rolling_at_a_blocking_obstacle():
  env = _MockEnv(6)
  # The ball at the origin, the target 4 m ahead; the obstacle 1.5 m ahead and
  # 0.2 m to the left (blocking), except in the last row (2 m to the side).
  env.target.target_w = torch.tensor([[4.0, 0.0]] * 6)
  env.target.obstacle_xy_w = torch.tensor([[1.5, 0.2]] * 5 + [[1.5, 2.0]])
  env.target.obstacle_present = torch.tensor([True, True, True, True, False, True])
  env.ball.data.root_link_lin_vel_w = _xyz(
    [(0.6, 0.0), (0.0, 0.6), (-0.6, 0.0), (0.05, 0.0), (0.6, 0.0), (0.6, 0.8)]
  )
  # Rolling at the target, nearly at the obstacle: cos = 1.5 / |(1.5, 0.2)|;
  # sideways: cos = 0.2 / |(1.5, 0.2)|; away (cos < 0), too slow (0.05 m/s),
  # obstacle absent, not blocking (though rolled straight at): nothing.
  at = math.hypot(1.5, 0.2)
  _close(
    rewards.ball_toward_obstacle(env),
    [(1.5 / at) ** 2, (0.2 / at) ** 2, 0.0, 0.0, 0.0, 0.0],
  )


def test_robot_way_round_pays_for_facing_the_way_round_a_blocker_on_the_way():
  env = _MockEnv(4)
  # The robot at the origin, the ball 1 m ahead in the world's +x; the robot faces
  # +x in rows 0 and 2-3 and the waypoint itself in row 1 (yaw atan2(-0.7, 0.5)).
  waypoint_yaw = math.degrees(math.atan2(-0.7, 0.5))
  env.robot.data.root_link_quat_w = _quat([0.0, waypoint_yaw, 0.0, 0.0])
  env.ball.data.root_link_pos_w = _xyz([(1.0, 0.0)] * 4)
  # The blocker 0.5 m ahead and 0.1 m to the left (on the way: pass it on the
  # right, at (0.5, 0.1 - 0.8)), except 0.9 m to the side in row 2 and absent in
  # row 3.
  env.target.obstacle_xy_w = torch.tensor(
    [[0.5, 0.1], [0.5, 0.1], [0.5, 0.9], [0.5, 0.1]]
  )
  env.target.obstacle_present = torch.tensor([True, True, True, False])
  std = 0.6
  facing_ball = math.exp(-(math.radians(waypoint_yaw) ** 2) / std**2)
  _close(
    rewards.robot_way_round(env, clearance=0.8, std=std), [facing_ball, 1.0, 0.0, 0.0]
  )
  # The around variant's yaw term pays the same on the way, and the paper's
  # (facing the ball) elsewhere.
  _close(
    rewards.robot_ball_yaw(env, std, detour_clearance=0.8),
    [facing_ball, 1.0, 1.0, 1.0],
  )


TESTED = {
  "ball_velocity_tracking",
  "ball_speed_tracking",
  "ball_heading_tracking",
  "robot_ball_yaw",
  "robot_ball_distance",
  "ball_target_progress",
  "ball_target_reached",
  "swing_phase",
  "stance_phase",
  "feet_distance",
  "contact_indicator",
  "foot_slip",
  "foot_swing_height",
  "face_command_direction",
  "obstacle_proximity",
  "ball_toward_obstacle",
  "robot_way_round",
}


def test_every_reward_term_has_a_test_here():
  defined = {
    name
    for name, obj in vars(rewards).items()
    if not name.startswith("_")
    and (inspect.isfunction(obj) or inspect.isclass(obj))
    and obj.__module__ == rewards.__name__
  }
  assert defined - TESTED == set(), "add a hand-computed test for the new term"
  assert TESTED - defined == set(), "a tested term was renamed or removed"


# Training metrics (mdp/metrics.py) on the same mock.


def test_ball_progress_is_the_distance_closed_toward_the_target():
  env = _MockEnv(3)
  env.target.target_w = torch.tensor([[3.0, 0.0], [3.0, 0.0], [0.0, 4.0]])
  env.ball.data.root_link_pos_w = _xyz([(1.0, 0.0), (1.0, 0.0), (3.0, 0.0)])
  env.ball.data.root_link_lin_vel_w = _xyz([(0.5, 0.0), (0.0, 0.5), (-0.6, 0.8)])
  # env 0: straight at the target at 0.5 m/s -> 0.5 x 0.02 = 0.01 m closed.
  # env 1: sideways -> nothing closed.
  # env 2: target direction (-3, 4) / 5 = (-0.6, 0.8), the velocity along it: 1 m/s.
  _close(metrics.ball_progress(env), [0.01, 0.0, 0.02])


def test_robot_ball_distance_is_planar():
  env = _MockEnv(2)
  env.robot.data.root_link_pos_w = _xyz([(0.0, 0.0, 0.7), (1.0, 1.0, 0.7)])
  env.ball.data.root_link_pos_w = _xyz([(3.0, 4.0, 0.11), (1.0, 1.0, 0.11)])
  _close(metrics.robot_ball_distance(env), [5.0, 0.0])
