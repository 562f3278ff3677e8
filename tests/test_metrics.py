"""The paper's metrics on hand-built trials and geometries, numbers worked by hand."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from dribblelab.eval.records import VelocitySums
from dribblelab.report.metrics import is_blocked, summarize


def _segment(
  e_vec: float = 0.0, e_spd: float = 0.0, n: int = 0, e_ang: float = 0.0, n_ang: int = 0
) -> VelocitySums:
  """One velocity segment's sums and counts."""
  return {
    "e_vec_sum": e_vec,
    "e_spd_sum": e_spd,
    "n": n,
    "e_ang_sum": e_ang,
    "n_ang": n_ang,
  }


def _trial(
  outcome: str,
  *,
  condition: str = "static",
  time: float | None = None,
  episode: float = 30.0,
  present: bool = True,
  robot_contacts: int = 0,
  ball_contacts: int = 0,
  clearance: float | None = 1.0,
  velocity: dict[str, VelocitySums] | None = None,
  perception: dict[str, Any] | None = None,
) -> dict[str, Any]:
  """A finished-trial record with neutral defaults: a :class:`TrialRecord` with
  an extra key (readers ignore it) and without the optional perception counts."""
  return {
    "condition": condition,
    "seed": 0,
    "trial": 0,
    "outcome": outcome,
    "episode_time_s": time if time is not None else episode,
    "time_to_target_s": time,
    "obstacle_present": present,
    "robot_obstacle_contacts": robot_contacts,
    "ball_obstacle_contacts": ball_contacts,
    "min_ball_obstacle_clearance_m": clearance if present else None,
    "velocity": velocity or {s: _segment() for s in ("all", "unblocked", "blocked")},
    "perception": perception
    or {
      "e_ball_pos_sum": 0.0,
      "e_ball_vel_sum": 0.0,
      "n_in_view": 0,
      "e_obs_pos_sum": 0.0,
      "e_obs_vel_sum": 0.0,
      "n_obs_in_view": 0,
      "n_steps": 0,
    },
    "extra_key_to_ignore": [1, 2, 3],
  }


# --- summarize: Table 1 ------------------------------------------------------


def _mixed() -> list[dict[str, Any]]:
  """Two successes, a fall, a ball loss and a timeout in the static condition."""
  return [
    _trial("success", time=10.0, clearance=1.0),
    _trial("success", time=14.0, robot_contacts=2, ball_contacts=1, clearance=0.2),
    _trial("fall", episode=5.0, robot_contacts=1, clearance=0.5),
    _trial("ball_lost", episode=8.0, ball_contacts=3, clearance=None),
    _trial("timeout", episode=30.0, clearance=2.0),
  ]


def test_mixed_outcomes_rates_and_times() -> None:
  s = summarize(_mixed())
  assert s["condition"] == "static"
  assert s["n_trials"] == 5
  assert s["SR"] == pytest.approx(40.0)
  assert s["FR"] == pytest.approx(20.0)
  assert s["LR"] == pytest.approx(20.0)
  # The timeout counts in neither FR nor LR.
  assert s["SR"] + s["FR"] + s["LR"] == pytest.approx(80.0)
  assert s["T2T"] == pytest.approx(12.0)
  # (10 + 14 + 30 + 30 + 30) / 5: every failure counts at the horizon.
  assert s["T2T_C"] == pytest.approx(22.8)
  assert s["outcome_counts"] == {"success": 2, "fall": 1, "ball_lost": 1, "timeout": 1}


def test_mixed_outcomes_contacts_and_clearance() -> None:
  s = summarize(_mixed())
  assert s["RCR"] == pytest.approx(40.0)  # 2 of 5 trials touched the robot
  assert s["RC_per_trial"] == pytest.approx(3 / 5)
  assert s["BCR"] == pytest.approx(40.0)  # 2 of 5 trials touched the ball
  assert s["BC_per_trial"] == pytest.approx(4 / 5)
  # Mean over the four trials with a clearance: (1.0 + 0.2 + 0.5 + 2.0) / 4.
  assert s["MBC"] == pytest.approx(0.925)


def test_no_successes() -> None:
  trials = [_trial("fall", episode=3.0), _trial("timeout")]
  s = summarize(trials)
  assert s["SR"] == 0.0
  assert s["T2T"] is None
  assert s["T2T_C"] == pytest.approx(30.0)
  assert summarize(trials, horizon_s=20.0)["T2T_C"] == pytest.approx(20.0)


def test_all_successes() -> None:
  s = summarize([_trial("success", time=8.0), _trial("success", time=12.0)])
  assert s["SR"] == 100.0
  assert s["FR"] == 0.0 and s["LR"] == 0.0
  assert s["T2T"] == pytest.approx(10.0)
  assert s["T2T_C"] == pytest.approx(10.0)


def test_no_obstacle_condition_has_no_obstacle_metrics() -> None:
  trials = [
    _trial("success", condition="no_obstacle", time=9.0, present=False),
    _trial("timeout", condition="no_obstacle", present=False),
  ]
  s = summarize(trials)
  for key in ("RCR", "RC_per_trial", "BCR", "BC_per_trial", "MBC"):
    assert s[key] is None, key
  assert s["SR"] == pytest.approx(50.0)


def test_contact_free_obstacle_trials_give_zeros_not_none() -> None:
  s = summarize([_trial("success", time=5.0, clearance=None)])
  assert s["RCR"] == 0.0 and s["RC_per_trial"] == 0.0
  assert s["BCR"] == 0.0 and s["BC_per_trial"] == 0.0
  assert s["MBC"] is None  # no trial recorded a clearance


# --- summarize: Tables 2 and 3 -----------------------------------------------


def _pooling_trials() -> list[dict[str, Any]]:
  """A long trial and a short one, so pooled and per-trial means differ."""
  long = _trial(
    "success",
    time=10.0,
    velocity={
      "all": _segment(e_vec=10.0, e_spd=5.0, n=10, e_ang=100.0, n_ang=5),
      "unblocked": _segment(e_vec=10.0, e_spd=5.0, n=10, e_ang=100.0, n_ang=5),
      "blocked": _segment(),
    },
    perception={
      "e_ball_pos_sum": 1.0,
      "e_ball_vel_sum": 2.0,
      "n_in_view": 10,
      "e_obs_pos_sum": 3.0,
      "e_obs_vel_sum": 0.6,
      "n_obs_in_view": 3,
      "n_steps": 20,
    },
  )
  short = _trial(
    "fall",
    episode=1.0,
    velocity={
      "all": _segment(e_vec=3.0, e_spd=2.0, n=1, e_ang=60.0, n_ang=1),
      "unblocked": _segment(),
      "blocked": _segment(e_vec=1.0, e_spd=0.4, n=2, e_ang=0.0, n_ang=0),
    },
    perception={
      "e_ball_pos_sum": 3.0,
      "e_ball_vel_sum": 1.0,
      "n_in_view": 2,
      "e_obs_pos_sum": 0.0,
      "e_obs_vel_sum": 0.0,
      "n_obs_in_view": 0,
      "n_steps": 10,
    },
  )
  return [long, short]


def test_velocity_is_pooled_over_steps() -> None:
  v = summarize(_pooling_trials())["velocity"]
  # Pooled 13/11, where the mean of per-trial means would be (1 + 3) / 2 = 2.
  assert v["all"]["e_vec"] == pytest.approx(13 / 11)
  assert v["all"]["e_spd"] == pytest.approx(7 / 11)
  # The angle pools over its own count: 160/6, not (20 + 60) / 2 = 40.
  assert v["all"]["e_ang"] == pytest.approx(160 / 6)
  assert v["unblocked"]["e_vec"] == pytest.approx(1.0)
  assert v["blocked"]["e_vec"] == pytest.approx(0.5)
  assert v["blocked"]["e_spd"] == pytest.approx(0.2)
  assert v["blocked"]["e_ang"] is None  # no step with a defined angle


def test_perception_is_pooled_over_in_view_steps() -> None:
  s = summarize(_pooling_trials())
  # 4/12, where the mean of per-trial means would be (0.1 + 1.5) / 2 = 0.8.
  assert s["e_ball_pos"] == pytest.approx(4 / 12)
  assert s["e_ball_vel"] == pytest.approx(3 / 12)
  assert s["e_obs_pos"] == pytest.approx(1.0)
  assert s["e_obs_vel"] == pytest.approx(0.2)
  # 100 * 12 / 30, where per-trial coverages would average (50 + 20) / 2 = 35.
  assert s["c_fov"] == pytest.approx(40.0)


def test_nothing_to_average_is_none() -> None:
  s = summarize([_trial("timeout", present=False, condition="no_obstacle")])
  assert s["e_ball_pos"] is None and s["e_obs_vel"] is None
  assert s["c_fov"] is None
  assert all(v is None for seg in s["velocity"].values() for v in seg.values())


# --- summarize: bad input ----------------------------------------------------


def test_empty_records_raise() -> None:
  with pytest.raises(ValueError, match="at least one"):
    summarize([])


def test_mixed_conditions_raise() -> None:
  trials = [_trial("success", time=3.0), _trial("fall", condition="attacker")]
  with pytest.raises(ValueError, match="one condition"):
    summarize(trials)


def test_unknown_outcome_raises() -> None:
  with pytest.raises(ValueError, match="unknown outcome"):
    summarize([_trial("exploded")])


def test_success_without_time_raises() -> None:
  with pytest.raises(ValueError, match="time_to_target_s"):
    summarize([_trial("success", time=None)])


# --- is_blocked --------------------------------------------------------------

# (ball, target, obstacle, present, expected): ball at the origin, target 4 m
# along +x unless noted.
_GEOMETRIES = [
  ((0, 0), (4, 0), (1.0, 0.0), True, True),  # ahead, on the line
  ((0, 0), (4, 0), (-1.0, 0.0), True, False),  # behind the ball
  ((0, 0), (1.5, 0), (1.8, 0.0), True, False),  # beyond a near target
  ((0, 0), (4, 0), (1.0, 0.74), True, True),  # lateral just inside
  ((0, 0), (4, 0), (1.0, -0.75), True, True),  # lateral exactly 0.75
  ((0, 0), (4, 0), (1.0, 0.76), True, False),  # lateral just outside
  ((0, 0), (4, 0), (2.0, 0.0), True, True),  # forward exactly 2.0
  ((0, 0), (4, 0), (2.01, 0.0), True, False),  # forward just beyond
  ((0, 0), (4, 0), (1.0, 0.0), False, False),  # inactive obstacle
  ((1, 1), (1, 1), (1.0, 1.0), True, False),  # ball on the target
  ((1, 1), (1, 1), (1.5, 1.0), True, False),  # ball on the target
  ((0, 0), (3, 4), (0.9, 1.2), True, True),  # diagonal, 1.5 m on the line
  ((0, 0), (0, 4), (1.0, 0.5), True, False),  # target along +y, 1 m aside
  ((0, 0), (0, 4), (0.5, 1.0), True, True),  # target along +y, 0.5 m aside
]


def _columns() -> tuple[np.ndarray, ...]:
  """The geometries as [N, 2] positions, [N] presence and [N] expectations."""
  ball, target, obstacle, present, expected = zip(*_GEOMETRIES, strict=True)
  return (
    np.array(ball, dtype=float),
    np.array(target, dtype=float),
    np.array(obstacle, dtype=float),
    np.array(present, dtype=bool),
    np.array(expected, dtype=bool),
  )


def test_is_blocked_numpy() -> None:
  ball, target, obstacle, present, expected = _columns()
  got = is_blocked(ball, target, obstacle, present)
  assert isinstance(got, np.ndarray) and got.dtype == bool
  np.testing.assert_array_equal(got, expected)


def test_is_blocked_numpy_batched_leading_axes() -> None:
  ball, target, obstacle, present, expected = _columns()
  shape = (2, len(expected) // 2)
  got = is_blocked(
    ball.reshape(*shape, 2),
    target.reshape(*shape, 2),
    obstacle.reshape(*shape, 2),
    present.reshape(shape),
  )
  assert got.shape == shape
  np.testing.assert_array_equal(got, expected.reshape(shape))


def test_is_blocked_without_present_means_all_active() -> None:
  ball, target, obstacle, present, expected = _columns()
  got = is_blocked(ball, target, obstacle)
  # Only the inactive row changes: it is blocked once every obstacle counts.
  inactive = ~present
  np.testing.assert_array_equal(got[~inactive], expected[~inactive])
  assert got[inactive].all()


def test_is_blocked_torch() -> None:
  torch = pytest.importorskip("torch")
  ball, target, obstacle, present, expected = (torch.from_numpy(a) for a in _columns())
  got = is_blocked(ball, target, obstacle, present)
  assert isinstance(got, torch.Tensor) and got.dtype == torch.bool
  assert torch.equal(got, expected)
  got32 = is_blocked(ball.float(), target.float(), obstacle.float(), present)
  assert torch.equal(got32, expected)
