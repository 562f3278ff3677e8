"""The paper's own published numbers (Tables 1-4), kept as data to compare against.

Every value here is copied from the paper, not computed by this package. None
stands for the paper's "--" (a metric that does not apply) and for rows the paper
does not print (e.g. the blocked segment without obstacles). Keys follow this
package's condition keys (``no_obstacle``, ``static``, ``attacker``) and metric
keys (see :func:`dribblelab.report.metrics.summarize`).
"""

from __future__ import annotations

PAPER_SEEDS = 5
"""The paper evaluates over 5 random seeds ..."""
PAPER_TRIALS_PER_SEED = 10
"""... with 10 trials per seed and condition ..."""
PAPER_TRIALS_PER_CONDITION = PAPER_SEEDS * PAPER_TRIALS_PER_SEED
"""... for 50 trials per condition."""

CONDITION_LABELS: dict[str, str] = {
  "no_obstacle": "No obstacles",
  "static": "Static obstacle",
  "attacker": "Ball attacker",
}
"""The paper's row labels for each condition key."""

SEGMENT_LABELS: dict[str, str] = {
  "all": "All timesteps",
  "unblocked": "Unblocked",
  "blocked": "Blocked",
}
"""The paper's Table 2 segment labels."""

_NO_OBSTACLE_METRICS = dict(
  RCR=None, RC_per_trial=None, BCR=None, BC_per_trial=None, MBC=None
)

PAPER_MAIN: dict[str, dict[str, float | None]] = {
  "no_obstacle": dict(
    SR=100.00, T2T=11.45, T2T_C=11.45, FR=0.00, LR=0.00, **_NO_OBSTACLE_METRICS
  ),
  "static": dict(
    SR=96.00,
    T2T=13.29,
    T2T_C=13.95,
    FR=4.00,
    LR=0.00,
    RCR=8.00,
    RC_per_trial=0.08,
    BCR=4.00,
    BC_per_trial=0.10,
    MBC=1.73,
  ),
  "attacker": dict(
    SR=46.00,
    T2T=11.82,
    T2T_C=21.64,
    FR=52.00,
    LR=2.00,
    RCR=68.00,
    RC_per_trial=0.72,
    BCR=40.00,
    BC_per_trial=0.70,
    MBC=1.36,
  ),
}
"""The paper's Table 1 (final-policy main task evaluation), as printed."""


def _velocity_row(
  e_vec: float | None = None, e_spd: float | None = None, e_ang: float | None = None
) -> dict[str, float | None]:
  """One Table 2 row; all None for a segment the paper does not print."""
  return {"e_vec": e_vec, "e_spd": e_spd, "e_ang": e_ang}


PAPER_VELOCITY: dict[str, dict[str, dict[str, float | None]]] = {
  # Without obstacles every step is unblocked, so the paper prints one "all" row.
  "no_obstacle": {
    "all": _velocity_row(0.71, 0.62, 28.39),
    "unblocked": _velocity_row(),
    "blocked": _velocity_row(),
  },
  # With obstacles the paper prints the two subsets and no "all" row.
  "static": {
    "all": _velocity_row(),
    "unblocked": _velocity_row(0.74, 0.62, 35.62),
    "blocked": _velocity_row(0.74, 0.60, 33.96),
  },
  "attacker": {
    "all": _velocity_row(),
    "unblocked": _velocity_row(0.74, 0.61, 34.27),
    "blocked": _velocity_row(0.79, 0.60, 43.00),
  },
}
"""The paper's Table 2 (velocity diagnostic): e_vec, e_spd [m/s], e_ang [deg]."""

PAPER_PERCEPTION: dict[str, dict[str, float | None]] = {
  "no_obstacle": dict(
    e_ball_pos=0.05, e_ball_vel=0.25, e_obs_pos=None, e_obs_vel=None, c_fov=75.43
  ),
  "static": dict(
    e_ball_pos=0.05, e_ball_vel=0.24, e_obs_pos=1.26, e_obs_vel=0.21, c_fov=76.74
  ),
  "attacker": dict(
    e_ball_pos=0.08, e_ball_vel=0.26, e_obs_pos=1.26, e_obs_vel=0.13, c_fov=78.39
  ),
}
"""The paper's Table 3 (perception): positions [m], velocities [m/s], c_fov [%]."""

PAPER_CURRICULUM: dict[int, dict[str, float | None]] = {
  1: {"no_obstacle": 100.0, "static": 24.0, "attacker": 2.0},
  2: {"no_obstacle": 68.0, "static": 42.0, "attacker": 2.0},
  3: {"no_obstacle": 90.0, "static": 88.0, "attacker": 46.0},
}
"""The paper's Table 4: success rate [%] by curriculum stage, then condition.

Stage 0 is excluded, as in the paper. The stage 3 row is a separate evaluation
from Table 1 (88 vs 96 for the static obstacle in the paper itself).
"""
