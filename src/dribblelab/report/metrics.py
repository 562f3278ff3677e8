"""The paper's evaluation metrics as pure functions: records in, numbers out.

No simulator import here: tools outside the package call these directly.
"""

from __future__ import annotations

from typing import Any

from dribblelab.eval.records import OUTCOMES, TrialRecord
from dribblelab.spec import (
  BLOCK_FORWARD_M,
  BLOCK_LATERAL_M,
  CONDITIONS,
  HORIZON_S,
  SEGMENTS,
  SUCCESS_RADIUS_M,
  Condition,
  is_blocked,
)

__all__ = [
  "BLOCK_FORWARD_M",
  "BLOCK_LATERAL_M",
  "CONDITIONS",
  "HORIZON_S",
  "OUTCOMES",
  "SEGMENTS",
  "SUCCESS_RADIUS_M",
  "Condition",
  "is_blocked",
  "summarize",
]


def _mean(values: list[float]) -> float | None:
  """Plain mean, or None (the paper's "--") when there is nothing to average."""
  return sum(values) / len(values) if values else None


def _pooled(total: float, count: int) -> float | None:
  """Sum over count, or None when no step contributed."""
  return total / count if count > 0 else None


def _percent(hits: int, total: int) -> float | None:
  """Share of ``total`` in percent, or None when ``total`` is zero."""
  return 100.0 * hits / total if total > 0 else None


def _check_condition(records: list[TrialRecord]) -> str:
  """The single condition shared by ``records``; raises on empty or mixed input."""
  if not records:
    raise ValueError("summarize() needs at least one trial record, got none")
  conditions = sorted({str(r["condition"]) for r in records})
  if len(conditions) != 1:
    raise ValueError(
      f"summarize() takes the trials of one condition, got a mix of {conditions}; "
      "group the records by 'condition' first"
    )
  for r in records:
    if r["outcome"] not in OUTCOMES:
      raise ValueError(
        f"unknown outcome {r['outcome']!r} (seed {r.get('seed')}, trial "
        f"{r.get('trial')}); expected one of {list(OUTCOMES)}"
      )
  return conditions[0]


def _success_time(record: TrialRecord) -> float:
  """Time to target of a successful trial; a success without one is a bad record."""
  t = record.get("time_to_target_s")
  if t is None:
    raise ValueError(
      f"successful trial without time_to_target_s (seed {record.get('seed')}, "
      f"trial {record.get('trial')})"
    )
  return float(t)


def _task_metrics(records: list[TrialRecord], horizon_s: float) -> dict[str, Any]:
  """Table 1's outcome and timing columns."""
  n = len(records)
  count = {o: sum(r["outcome"] == o for r in records) for o in OUTCOMES}
  success_times = [_success_time(r) for r in records if r["outcome"] == "success"]
  # Censoring at the horizon keeps a policy that rarely succeeds from looking fast.
  censored = [
    _success_time(r) if r["outcome"] == "success" else horizon_s for r in records
  ]
  return {
    "SR": _percent(count["success"], n),
    "T2T": _mean(success_times),
    "T2T_C": _mean(censored),
    # Timeouts are neither falls nor ball losses, so SR + FR + LR may be < 100.
    "FR": _percent(count["fall"], n),
    "LR": _percent(count["ball_lost"], n),
    "outcome_counts": count,
  }


def _obstacle_metrics(records: list[TrialRecord]) -> dict[str, Any]:
  """Table 1's safety columns, over the trials that had an obstacle."""
  with_obstacle = [r for r in records if r.get("obstacle_present")]
  if not with_obstacle:
    return {k: None for k in ("RCR", "RC_per_trial", "BCR", "BC_per_trial", "MBC")}
  n = len(with_obstacle)
  robot = [int(r["robot_obstacle_contacts"]) for r in with_obstacle]
  ball = [int(r["ball_obstacle_contacts"]) for r in with_obstacle]
  clearances = [
    float(r["min_ball_obstacle_clearance_m"])
    for r in with_obstacle
    if r.get("min_ball_obstacle_clearance_m") is not None
  ]
  return {
    "RCR": _percent(sum(c > 0 for c in robot), n),
    "RC_per_trial": sum(robot) / n,
    "BCR": _percent(sum(c > 0 for c in ball), n),
    "BC_per_trial": sum(ball) / n,
    "MBC": _mean(clearances),
  }


def _velocity_metrics(records: list[TrialRecord]) -> dict[str, dict[str, Any]]:
  """Table 2, pooled over time steps so long trials weigh by their length."""
  out: dict[str, dict[str, Any]] = {}
  for segment in SEGMENTS:
    parts = [r["velocity"][segment] for r in records]
    n = sum(int(p["n"]) for p in parts)
    n_ang = sum(int(p["n_ang"]) for p in parts)
    out[segment] = {
      "e_vec": _pooled(sum(float(p["e_vec_sum"]) for p in parts), n),
      "e_spd": _pooled(sum(float(p["e_spd_sum"]) for p in parts), n),
      # The angle is undefined at zero speed, so it has its own step count.
      "e_ang": _pooled(sum(float(p["e_ang_sum"]) for p in parts), n_ang),
    }
  return out


def _perception_metrics(records: list[TrialRecord]) -> dict[str, Any]:
  """Table 3, pooled over the steps with the ball in the camera's view (the
  paper's gating, for the obstacle errors too), and only over steps where the
  policy gave estimates."""
  parts = [r["perception"] for r in records]

  def total(key: str) -> float:
    return sum(float(p[key]) for p in parts)

  def estimated(key: str, fallback: str) -> int:
    # A policy without estimates (the privileged one) records n_estimated = 0, so
    # its errors come out as None rather than as a perfect 0.
    return int(sum(float(p.get(key, p[fallback])) for p in parts))

  n_in_view = int(total("n_in_view"))
  n_estimated = estimated("n_estimated", "n_in_view")
  n_obs_estimated = estimated("n_obs_estimated", "n_obs_in_view")
  return {
    "e_ball_pos": _pooled(total("e_ball_pos_sum"), n_estimated),
    "e_ball_vel": _pooled(total("e_ball_vel_sum"), n_estimated),
    "e_obs_pos": _pooled(total("e_obs_pos_sum"), n_obs_estimated),
    "e_obs_vel": _pooled(total("e_obs_vel_sum"), n_obs_estimated),
    "c_fov": _percent(n_in_view, int(total("n_steps"))),
  }


def summarize(
  records: list[TrialRecord], horizon_s: float = HORIZON_S
) -> dict[str, Any]:
  """The paper's Tables 1-3 metrics for the finished trials of one condition.

  Keys: ``condition``, ``n_trials``, ``outcome_counts``; Table 1's ``SR, T2T,
  T2T_C, FR, LR`` and ``RCR, RC_per_trial, BCR, BC_per_trial, MBC``; Table 2's
  ``velocity[segment][e_vec|e_spd|e_ang]`` for segments all/unblocked/blocked;
  Table 3's ``e_ball_pos, e_ball_vel, e_obs_pos, e_obs_vel, c_fov``. Rates are in
  percent. The obstacle metrics are taken over the trials with an obstacle and
  are None when there is none. Any metric with nothing to average is None.

  Raises ValueError on an empty list, mixed conditions or an unknown outcome.
  """
  condition = _check_condition(records)
  summary: dict[str, Any] = {"condition": condition, "n_trials": len(records)}
  summary.update(_task_metrics(records, horizon_s))
  summary.update(_obstacle_metrics(records))
  summary["velocity"] = _velocity_metrics(records)
  summary.update(_perception_metrics(records))
  return summary
