"""Learning curves of a run: one CSV and one PNG per stage, read from the
tensorboard logs that rsl_rl (phase 1) and the distillation (phase 2) write.

A stage resumed across sessions leaves several event files in its folder; they
are merged by iteration, the latest value winning. Training hours are the sum of
the logged collection and update times of the iterations, so pauses between
sessions do not count.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from dribblelab.arguments import require_writable_dir
from dribblelab.configs import CurvesConfig
from dribblelab.errors import DribbleError
from dribblelab.files import atomic_output, atomic_write_text
from dribblelab.spec import (
  CONTROL_DT_S,
  ENDS_PREFIX,
  STUDENT_ENDS_PREFIX,
  TERMINATION_PREFIX,
  TERMINATIONS,
  VARIANT_TERMINATIONS,
)

PHASE1_ENDS = TERMINATIONS + VARIANT_TERMINATIONS
"""The ends a phase-1 stage may log: the paper's, and an avoidance variant's."""

PHASE2_FOLDERS = ("phase2", "phase2_robust")
"""Phase 2 and its module continued under the robust fine-tune's actor."""
STAGE_FOLDERS = (
  "walk",
  "stage0",
  "stage1",
  "stage2",
  "stage3",
  "robust",
  *PHASE2_FOLDERS,
)
PHASE1_COLUMNS = {
  "return": "Train/mean_reward",
  "episode_length_steps": "Train/mean_episode_length",
  "imitation": "Loss/imitation",
  "walk_velocity_error_mps": "Episode_Metrics/velocity_error",
  "walk_commanded_speed_mps": "Episode_Metrics/commanded_speed",
  "ball_target_distance_m": "Metrics/target/ball_target_distance",
  "robot_ball_distance_m": "Episode_Metrics/robot_ball_distance",
  "ball_progress_m": "Episode_Metrics/ball_progress",
  "action_std": "Policy/mean_std",
  # Issue 25: how much the actor's action moves when the obstacle moves 0.3 m
  # (policy/probe.py), and the share of episodes that touched it.
  "obstacle_sensitivity": "Loss/obstacle_sensitivity",
  "robot_obstacle_touched": "Episode_Metrics/robot_obstacle_touched",
  "robot_obstacle_contact_per_step": "Episode_Metrics/robot_obstacle_contact",
}
"""CSV column -> tensorboard tag, for phase-1 stages (absent tags are left empty)."""
PHASE2_COLUMNS = {
  "latent_loss": "Distill/latent",
  # The loss a constant (the window's mean latent) would score: the yardstick
  # the latent loss has to fall below.
  "latent_spread": "Distill/latent_spread",
  "ball_pos_error_m": "Distill/ball_pos_error_m",
  "ball_vel_error_mps": "Distill/ball_vel_error_mps",
  "obstacle_pos_loss_m2": "Distill/obs_pos",
  "teacher_mix": "Distill/teacher_mix",
  "teacher_share": "Distill/teacher_share",
  "student_ball_in_view": "Distill/student_ball_in_view",
  "student_episode_length_s": "Distill/student_episode_length_s",
}


@dataclass
class Curve:
  stage: str
  columns: list[str]
  rows: list[dict[str, float | None]]


def _scalars(folder: Path) -> dict[str, dict[int, float]]:
  """tag -> {iteration: value}, merged over every event file in ``folder``."""
  merged: dict[str, dict[int, tuple[float, float]]] = {}
  for path in sorted(folder.glob("events.out.tfevents.*")):
    events = EventAccumulator(str(path), size_guidance={"scalars": 0})
    events.Reload()
    for tag in events.Tags()["scalars"]:
      series = merged.setdefault(tag, {})
      for event in events.Scalars(tag):
        seen = series.get(event.step)
        if seen is None or event.wall_time >= seen[0]:
          series[event.step] = (event.wall_time, event.value)
  return {tag: {s: v for s, (_, v) in series.items()} for tag, series in merged.items()}


def _run_config(folder: Path) -> dict | None:
  for name in ("train_config.json", "distill_config.json"):
    path = folder / name
    if path.is_file():
      return json.loads(path.read_text())
  return None


def _samples_per_iteration(folder: Path) -> int | None:
  config = _run_config(folder)
  if config is None:
    return None
  return int(config["num_envs"]) * int(config["num_steps_per_env"])


def logged_collection_size(
  fps: float, seconds: float, steps_per_env: int, previous: int | None = None
) -> int | None:
  """The samples of one iteration from rsl_rl's logged rate: it logs
  ``int(samples / seconds)``, so the samples lie in [fps t, fps t + t), and they are
  a whole number of envs x steps: the previous iteration's size where it fits,
  else the smallest that does. None without a usable rate.

  A run resumed at another env count (`--num-envs`) keeps one config file, of the
  last piece; the log knows what each iteration collected."""
  if fps <= 0 or seconds <= 0:
    return None
  low, high = fps * seconds, fps * seconds + seconds
  if previous is not None and low <= previous < high:
    return previous
  return math.ceil(low / steps_per_env) * steps_per_env


def stage_curve(folder: Path) -> Curve:
  """The curve of one stage folder (phase 1 or phase 2)."""
  scalars = _scalars(folder)
  phase2 = folder.name in PHASE2_FOLDERS
  columns = PHASE2_COLUMNS if phase2 else PHASE1_COLUMNS
  anchor = "Distill/latent" if phase2 else "Train/mean_reward"
  iterations = sorted(scalars.get(anchor, {}))
  per_iteration = _samples_per_iteration(folder) or 0
  steps_per_env = int((_run_config(folder) or {}).get("num_steps_per_env", 0))
  fps_log = scalars.get("Perf/total_fps", {})
  seconds = 0.0
  samples = 0
  size: int | None = None
  rows = []
  for it in iterations:
    row: dict[str, float | None] = {"iteration": it}
    step_s = sum(
      scalars.get(tag, {}).get(it, 0.0)
      for tag in ("Perf/collection_time", "Perf/learning_time", "Distill/iteration_s")
    )
    logged = None
    if it in fps_log and steps_per_env:
      logged = logged_collection_size(fps_log[it], step_s, steps_per_env, size)
    size = logged or size or per_iteration  # phase 2 logs no rate: its config's
    samples += size
    row["samples"] = samples
    seconds += step_s
    row["hours"] = seconds / 3600.0
    for column, tag in columns.items():
      row[column] = scalars.get(tag, {}).get(it)
    if phase2:
      # Phase 2 counts the ends of every episode and of the student's alone,
      # since it began to log them (absent before: left empty).
      _add_shares(row, _student_ends(scalars, it), "student_")
    else:
      length = row["episode_length_steps"]
      row["episode_length_s"] = None if length is None else length * CONTROL_DT_S
      counts, counted = _episode_ends(scalars, it)
      _add_shares(row, counts)
      row["ends_counted"] = counted
    rows.append(row)
  names = ["iteration", "samples", "hours", *columns]
  if phase2:
    names += [f"student_{t}_share" for t in TERMINATIONS]
  else:
    names += ["episode_length_s", *(f"{t}_share" for t in PHASE1_ENDS)]
  return Curve(folder.name, names, rows)


def _logged_ends(curve: Curve) -> tuple[str, ...]:
  """The paper's ends, and a variant's where this stage's episodes ended by it."""
  extra = tuple(
    t for t in VARIANT_TERMINATIONS if any(r.get(f"{t}_share") for r in curve.rows)
  )
  return TERMINATIONS + extra


def _add_shares(
  row: dict[str, float | None], counts: dict[str, float | None], prefix: str = ""
) -> None:
  """Each termination's share of the iteration's episode ends, and (kept out of
  the CSV: a block's share pools its iterations' counts) the count itself."""
  total = sum(v for v in counts.values() if v is not None)
  for name, count in counts.items():
    share = None if count is None or total <= 0 else count / total
    row[f"{prefix}{name}_share"] = share
    row[f"{prefix}{name}_ends"] = count


def _student_ends(
  scalars: dict[str, dict[int, float]], it: int
) -> dict[str, float | None]:
  """Phase 2 iteration ``it``'s ends of student-driven episodes per termination;
  None where the iteration logged none (older runs, or a teacher-only one)."""
  if not scalars.get(STUDENT_ENDS_PREFIX + "episodes", {}).get(it):
    return dict.fromkeys(TERMINATIONS)
  return {
    name: scalars.get(STUDENT_ENDS_PREFIX + name, {}).get(it, 0.0)
    for name in TERMINATIONS
  }


def _episode_ends(
  scalars: dict[str, dict[int, float]], it: int
) -> tuple[dict[str, float | None], bool]:
  """Iteration ``it``'s episode ends per termination, and whether they are counts.

  Runs since this project's runner counted them log ``Episode_Ends/<term>``.
  Older logs have only rsl_rl's ``Episode_Termination/<term>``, the iteration's
  count divided by the number of its steps where some episode ended: right for
  the shares within one iteration, but a block pooled from them weighs each
  iteration by that unlogged number, so its shares are approximate."""
  counted = any(it in scalars.get(ENDS_PREFIX + name, {}) for name in PHASE1_ENDS)
  # A term missing from a counted iteration ended none of its episodes.
  prefix, unlogged = (ENDS_PREFIX, 0.0) if counted else (TERMINATION_PREFIX, None)
  ends = {
    name: scalars.get(prefix + name, {}).get(it, unlogged) for name in PHASE1_ENDS
  }
  return ends, counted


def write_csv(curve: Curve, path: Path) -> None:
  with atomic_output(path) as tmp, tmp.open("w", newline="") as f:
    writer = csv.DictWriter(f, fieldnames=curve.columns, extrasaction="ignore")
    writer.writeheader()
    for row in curve.rows:
      writer.writerow({k: "" if v is None else v for k, v in row.items()})


def _series(curve: Curve, column: str) -> tuple[list[float], list[float]]:
  pairs = [
    (float(r["samples"] or 0), float(v))
    for r in curve.rows
    if (v := r.get(column)) is not None
  ]
  return [p[0] for p in pairs], [p[1] for p in pairs]


def plot(curve: Curve, path: Path) -> None:
  """Panels against samples, the top axis in training hours."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  if curve.stage in PHASE2_FOLDERS:
    panels = [
      ("latent loss and spread", ["latent_loss", "latent_spread"]),
      ("ball position error [m]", ["ball_pos_error_m"]),
      ("ball velocity error [m/s]", ["ball_vel_error_mps"]),
      (
        "teacher's probability and share; ball in view (student)",
        ["teacher_mix", "teacher_share", "student_ball_in_view"],
      ),
      (
        "student-driven episodes: share of ends",
        [f"student_{t}_share" for t in TERMINATIONS],
      ),
      ("student-driven episodes: length [s]", ["student_episode_length_s"]),
    ]
  else:
    task = (
      (
        "walk: commanded speed and tracking error [m/s]",
        ["walk_commanded_speed_mps", "walk_velocity_error_mps"],
      )
      if curve.stage == "walk"
      else ("imitation loss", ["imitation"])
      if curve.stage in ("stage1", "stage2", "stage3", "robust")
      else (
        "ball [m]: robot-ball mean, progress, target at end",
        ["robot_ball_distance_m", "ball_progress_m", "ball_target_distance_m"],
      )
    )
    panels = [
      ("mean episode return", ["return"]),
      ("episode length [s]", ["episode_length_s"]),
      ("share of episode ends", [f"{t}_share" for t in _logged_ends(curve)]),
      task,
    ]
  rows = len(panels) // 2
  fig, axes = plt.subplots(rows, 2, figsize=(10, 3.25 * rows), constrained_layout=True)
  for ax, (title, columns) in zip(axes.flat, panels, strict=True):
    for column in columns:
      x, y = _series(curve, column)
      if y:
        ax.plot(x, y, label=column.removesuffix("_share"))
    ax.set_title(title)
    ax.set_xlabel("samples")
    ax.grid(alpha=0.3)
    if len(columns) > 1:
      ax.legend(fontsize=8)
  hours = [float(r["hours"] or 0) for r in curve.rows]
  samples = [float(r["samples"] or 0) for r in curve.rows]
  if curve.rows and samples[-1] > 0:
    fig.suptitle(
      f"{curve.stage}: {len(curve.rows)} iterations, {samples[-1] / 1e6:.1f} M samples, "
      f"{hours[-1]:.2f} h of training"
    )
  with atomic_output(path) as tmp:
    fig.savefig(tmp, dpi=110)
  plt.close(fig)


def write_curves(run_dir: Path, out: Path) -> list[Path]:
  """CSV and PNG for every stage folder of ``run_dir`` that has logs."""
  if not run_dir.is_dir():
    raise DribbleError(f"run directory '{run_dir}' does not exist: check --run-dir.")
  written = []
  for name in STAGE_FOLDERS:
    folder = run_dir / name
    if not folder.is_dir() or not any(folder.glob("events.out.tfevents.*")):
      continue
    curve = stage_curve(folder)
    if not curve.rows:
      continue
    out.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = out / f"curves_{name}.csv", out / f"curves_{name}.png"
    write_csv(curve, csv_path)
    plot(curve, png_path)
    written += [csv_path, png_path]
  if not written:
    raise DribbleError(
      f"'{run_dir}' holds no training logs (walk/, stage0-3/, robust/, phase2/, "
      "phase2_robust/ with tensorboard event files): train something first."
    )
  return written


COMPARE_WINDOW = 50
"""Iterations per row of a comparison table, and the smoothing window of its plot."""
COMPARE_COLUMNS = {
  "walk": ("return", "fall_share", "walk_velocity_error_mps", "action_std"),
  "stage0": (
    "return",
    "success_share",
    "fall_share",
    "robot_ball_distance_m",
    "ball_progress_m",
    "action_std",
  ),
  "phase2": ("latent_loss", "ball_pos_error_m", "ball_vel_error_mps", "teacher_mix"),
}
"""What a comparison of two runs of a stage puts side by side; see
:func:`compare_columns` for the stages after stage 0."""
OBSTACLE_STAGES = ("stage2", "stage3", "robust")
"""The stages with obstacles, whose comparisons also show how the blocker fares."""


def compare_columns(stage: str) -> tuple[str, ...]:
  """Stage 1 as stage 0 with the imitation loss; the obstacle stages (2, 3 and the
  robust fine-tune) also with the share of episodes that touch the blocker and the
  actor's logged sensitivity to it (issue 25)."""
  if stage == "stage1" or stage in OBSTACLE_STAGES:
    columns = (*COMPARE_COLUMNS["stage0"][:-1], "imitation")
    if stage in OBSTACLE_STAGES:
      columns += ("robot_obstacle_touched", "obstacle_sensitivity")
    return columns
  return COMPARE_COLUMNS["phase2" if stage in PHASE2_FOLDERS else stage]


def window_means(curve: Curve, column: str, window: int) -> dict[int, float | None]:
  """First iteration of each ``window``-iteration block -> the mean of ``column``
  over the block's logged values (None where it logged none). A termination's
  share is of all the block's episode ends, its counts pooled, so that an
  iteration where few episodes ended weighs little."""
  blocks: dict[int, list[dict]] = {}
  for row in curve.rows:
    blocks.setdefault(int(row["iteration"] or 0) // window * window, []).append(row)
  return {start: _block_mean(rows, column) for start, rows in sorted(blocks.items())}


def _block_mean(rows: list[dict], column: str) -> float | None:
  if column.endswith("_share"):
    ends = [sum(r.get(f"{name}_ends") or 0.0 for r in rows) for name in TERMINATIONS]
    name = column.removesuffix("_share")
    share_of = sum(r.get(f"{name}_ends") or 0.0 for r in rows)
    return share_of / sum(ends) if sum(ends) > 0 else None
  values = [float(v) for r in rows if (v := r.get(column)) is not None]
  return sum(values) / len(values) if values else None


def comparison_table(curves: dict[str, Curve], window: int = COMPARE_WINDOW) -> str:
  """A Markdown table: one row per run and block of ``window`` iterations, over
  the whole blocks every run reached (blocks count from iteration 0 in each run)."""
  stage = next(iter(curves.values())).stage
  columns = compare_columns(stage)
  means = {
    label: {c: window_means(curve, c, window) for c in columns}
    for label, curve in curves.items()
  }
  reached = min(int(curve.rows[-1]["iteration"] or 0) for curve in curves.values())
  shared = [
    start
    for start in sorted(set.intersection(*(set(m[columns[0]]) for m in means.values())))
    if start + window - 1 <= reached
  ]
  lines = [
    f"| iterations | run | {' | '.join(columns)} |",
    "|:--|:--|" + "--:|" * len(columns),
  ]
  approximate = False
  for start in shared:
    for label, curve in curves.items():
      counted = all(
        r.get("ends_counted")
        for r in curve.rows
        if start <= int(r["iteration"] or 0) < start + window
      )
      approximate |= not counted
      cells = [
        "" if (v := means[label][c].get(start)) is None else _cell(c, v, counted)
        for c in columns
      ]
      lines.append(f"| {start}-{start + window - 1} | {label} | {' | '.join(cells)} |")
  if approximate:
    lines += [
      "",
      "~: approximate; these iterations were logged before the runner counted "
      "episode ends (Episode_Ends/*), and rsl_rl's Episode_Termination/* are "
      "per-step means, which a block cannot pool exactly.",
    ]
  return "\n".join(lines) + "\n"


def _cell(column: str, value: float, counted: bool = True) -> str:
  if column.endswith("_share"):
    return f"{'' if counted else '~'}{100 * value:.1f}%"
  return f"{value:.3g}"


def _trailing(
  curve: Curve, column: str, window: int
) -> tuple[list[float], list[float]]:
  """(samples, ``column`` over the trailing ``window`` iterations) at each logged
  iteration: per-iteration values are noisy. Shares pool the window's episode
  ends, as the tables do: after a resume every env restarts at once and whole
  iterations see no time-out, where a per-iteration share would read only the
  successes and falls."""
  xs, ys = [], []
  for i, row in enumerate(curve.rows):
    value = _block_mean(curve.rows[max(0, i - window + 1) : i + 1], column)
    if value is not None and row.get(column) is not None:
      xs.append(float(row["samples"] or 0))
      ys.append(value)
  return xs, ys


def plot_comparison(
  curves: dict[str, Curve], path: Path, window: int = COMPARE_WINDOW
) -> None:
  """One panel per compared column, one line per run, against samples."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  stage = next(iter(curves.values())).stage
  columns = compare_columns(stage)
  ncols = 3 if len(columns) > 4 else 2
  nrows = math.ceil(len(columns) / ncols)
  fig, axes = plt.subplots(
    nrows, ncols, figsize=(4.6 * ncols, 3.3 * nrows), constrained_layout=True
  )
  for ax in axes.flat[len(columns) :]:
    ax.set_visible(False)
  for ax, column in zip(axes.flat, columns, strict=False):
    for label, curve in curves.items():
      x, y = _trailing(curve, column, window)
      if y:
        ax.plot(x, y, label=label)
    ax.set_title(
      column.removesuffix("_share") + (" share" if "_share" in column else "")
    )
    ax.set_xlabel("samples")
    ax.grid(alpha=0.3)
    if ax.lines:
      ax.legend(fontsize=8)
  fig.suptitle(f"{stage}: runs compared (trailing mean over {window} iterations)")
  with atomic_output(path) as tmp:
    fig.savefig(tmp, dpi=110)
  plt.close(fig)


def run_labels(run_dirs: list[Path]) -> list[str]:
  """Each run's folder name, or its whole path where two names collide."""
  names = [p.name for p in run_dirs]
  return [
    n if names.count(n) == 1 else str(p) for n, p in zip(names, run_dirs, strict=True)
  ]


def check_comparable(run_dirs: list[Path]) -> None:
  """Refuse a run that is missing or listed twice (as --run-dir and --compare)."""
  seen: dict[Path, Path] = {}
  for run_dir in run_dirs:
    if not run_dir.is_dir():
      raise DribbleError(f"run directory '{run_dir}' does not exist: check --compare.")
    resolved = run_dir.resolve()
    if resolved in seen:
      raise DribbleError(
        f"'{run_dir}' and '{seen[resolved]}' are the same run: --compare takes "
        "other runs than --run-dir, each once."
      )
    seen[resolved] = run_dir


def write_comparison(run_dirs: list[Path], out: Path) -> list[Path]:
  """For each stage that two or more of ``run_dirs`` logged: compare_<stage>.png
  (smoothed curves, one line per run) and compare_<stage>.md (block means)."""
  check_comparable(run_dirs)
  written = []
  for name in STAGE_FOLDERS:
    curves = {}
    for label, run_dir in zip(run_labels(run_dirs), run_dirs, strict=True):
      folder = run_dir / name
      if folder.is_dir() and any(folder.glob("events.out.tfevents.*")):
        curve = stage_curve(folder)
        if curve.rows:
          curves[label] = curve
    if len(curves) < 2:
      continue
    out.mkdir(parents=True, exist_ok=True)
    png_path, md_path = out / f"compare_{name}.png", out / f"compare_{name}.md"
    plot_comparison(curves, png_path)
    atomic_write_text(md_path, comparison_table(curves))
    written += [png_path, md_path]
  if not written:
    raise DribbleError(
      "no stage was logged by two of the compared runs: --compare needs a run "
      "with the same stage folder (walk/, stage0-3/, robust/, phase2/, phase2_robust/) as "
      "--run-dir."
    )
  return written


def curves(cfg: CurvesConfig) -> list[Path]:
  """`dribble curves`: a run's curves into ``cfg.out`` (default RUN/curves), and
  with ``cfg.compare`` the runs side by side; returns the written paths."""
  out = cfg.out or cfg.run_dir / "curves"
  require_writable_dir(out, "--out")
  if cfg.compare:
    check_comparable([cfg.run_dir, *cfg.compare])  # before anything is written
  written = write_curves(cfg.run_dir, out)
  if cfg.compare:
    written += write_comparison([cfg.run_dir, *cfg.compare], out)
  return written
