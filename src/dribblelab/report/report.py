"""Tables and plots of an evaluation run, next to the paper's own numbers.

Everything reads plain records and summaries (see :mod:`dribblelab.report.metrics`),
so it runs without the simulator. Plots use matplotlib's Agg canvas directly and
never touch pyplot's global backend state.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from dribblelab.configs import ReportConfig
from dribblelab.errors import BadRecordsError, MissingInputError
from dribblelab.eval.records import TrialRecord, read_records
from dribblelab.files import atomic_output, atomic_write_text
from dribblelab.report.metrics import (
  CONDITIONS,
  HORIZON_S,
  OUTCOMES,
  SUCCESS_RADIUS_M,
  summarize,
)
from dribblelab.report.paper import (
  CONDITION_LABELS,
  PAPER_CURRICULUM,
  PAPER_MAIN,
  PAPER_PERCEPTION,
  PAPER_TRIALS_PER_CONDITION,
  PAPER_VELOCITY,
  SEGMENT_LABELS,
)
from dribblelab.spec import ORACLE_NONE

NOT_VISUAL_MODE = "not-applicable"
OUT_OF_VIEW_MODES: dict[str, str] = {
  "none": (
    "depth only: no ground truth at any step, not even while the ball is out of "
    "the camera's view (stricter than the paper)"
  ),
  "ground-truth": (
    "while the ball is out of the camera's view, the true ball position replaces "
    "the visual module's estimate of it, and only it (the paper's protocol)"
  ),
  NOT_VISUAL_MODE: (
    "does not apply: this policy has no visual module; it reads the simulator's "
    "ball and obstacle state at every step"
  ),
}
"""How a deployable policy's ball position is filled while the ball is outside the
camera's view; a privileged (or random, or zero) policy's tables say the mode does
not apply."""
STRICT_MODE = "none"
"""The out-of-view mode of the second, stricter "ours" row."""
STRICT_SOURCE = ("ours_strict", "ours, strict")
"""(CSV key, display label) of the stricter row."""

EVAL_COMMAND = "dribble eval CHECKPOINT --out DIR"
"""The command that produces an evaluation directory."""
MAX_TRAJECTORY_PANELS = 12
"""At most this many trajectory subplots (a 4 x 3 grid); later files are left out."""
TRAJECTORIES_PER_CONDITION = 3
"""How many trajectories per condition :func:`build_report` draws."""

_OUTCOME_COLORS = {
  "success": "tab:green",
  "fall": "tab:red",
  "ball_lost": "tab:orange",
  "timeout": "tab:gray",
}


def format_value(x: float | None, digits: int = 2) -> str:
  """``x`` with ``digits`` decimals; the paper's "--" for None (or NaN)."""
  if x is None or (isinstance(x, float) and math.isnan(x)):
    return "--"
  return f"{float(x):.{digits}f}"


def condition_label(condition: str) -> str:
  """The paper's display label of a condition key (the key itself if unknown)."""
  return CONDITION_LABELS.get(condition, condition)


def _ordered_conditions(keys: Sequence[str]) -> list[str]:
  """The paper's condition order first, then any other keys as given."""
  return [c for c in CONDITIONS if c in keys] + [c for c in keys if c not in CONDITIONS]


# --- Tables -----------------------------------------------------------------


@dataclass(frozen=True)
class _Column:
  """One numeric column: CSV key, display name and unit."""

  key: str
  md: str
  tex: str
  unit: str = ""

  @property
  def md_header(self) -> str:
    """Name with its unit, as one Markdown header cell."""
    return f"{self.md} [{self.unit}]" if self.unit else self.md

  @property
  def tex_unit(self) -> str:
    """The unit line of the paper's two-line LaTeX header."""
    return f"[{_tex_escape(self.unit)}]" if self.unit else ""


@dataclass(frozen=True)
class _Row:
  """One table row: label cells for CSV (keys) and for display, then the values."""

  csv_labels: tuple[str, ...]
  labels: tuple[str, ...]
  values: tuple[float | None, ...]


@dataclass(frozen=True)
class _Table:
  """Everything one table needs to be written as Markdown, LaTeX and CSV."""

  stem: str
  title: str
  tex_label: str
  csv_label_keys: tuple[str, ...]
  label_headers: tuple[str, ...]
  columns: tuple[_Column, ...]
  rows: tuple[_Row, ...]
  notes: tuple[str, ...] = ()
  digits: int = 2


def _tex_escape(text: str) -> str:
  """Escapes the LaTeX specials that can occur in labels and units."""
  for char in ("\\", "&", "%", "#", "_", "$"):
    text = text.replace(char, "\\" + char)
  return text


def _md_lines(table: _Table) -> list[str]:
  """The table as a Markdown document: title, notes, pipe table."""
  header = [*table.label_headers, *(c.md_header for c in table.columns)]
  lines = [f"# {table.title}", ""]
  lines += [f"{note}  " for note in table.notes]
  lines += ["", "| " + " | ".join(header) + " |"]
  lines.append("|" + "|".join([":--"] * len(table.label_headers)) + "|")
  lines[-1] += "|".join(["--:"] * len(table.columns)) + "|"
  for row in table.rows:
    cells = [*row.labels, *(format_value(v, table.digits) for v in row.values)]
    lines.append("| " + " | ".join(cells) + " |")
  return lines


def _tex_lines(table: _Table) -> list[str]:
  """The table as a LaTeX booktabs float with the paper's two-line header."""
  n_labels = len(table.label_headers)
  spec = "l" * n_labels + "c" * len(table.columns)
  names = [_tex_escape(h) for h in table.label_headers] + [c.tex for c in table.columns]
  units = [""] * n_labels + [c.tex_unit for c in table.columns]
  lines = [
    "% Generated by dribblelab.report.report; rows labelled 'paper' are the paper's.",
    "\\begin{table}[t]",
    "\\centering",
    f"\\begin{{tabular}}{{{spec}}}",
    "\\toprule",
    " & ".join(names) + " \\\\[-0.35em]",
    " & ".join(units) + " \\\\",
    "\\midrule",
  ]
  for row in table.rows:
    cells = [_tex_escape(x) for x in row.labels]
    cells += [format_value(v, table.digits) for v in row.values]
    lines.append(" & ".join(cells) + " \\\\")
  lines += [
    "\\bottomrule",
    "\\end{tabular}",
    # LaTeX numbers the table itself, so the caption drops our "Table N: " prefix.
    f"\\caption{{{_tex_escape(table.title.split(': ', 1)[-1])}}}",
    f"\\label{{{table.tex_label}}}",
    "\\end{table}",
  ]
  return lines


def _write_csv(table: _Table, path: Path) -> None:
  """The table as CSV with machine keys; full precision, empty cells for None."""
  with atomic_output(path) as tmp, tmp.open("w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow([*table.csv_label_keys, *(c.key for c in table.columns)])
    for row in table.rows:
      values = ["" if v is None else repr(float(v)) for v in row.values]
      writer.writerow([*row.csv_labels, *values])


def _write_table(table: _Table, out_dir: Path) -> list[Path]:
  """Writes ``table`` as ``.md``, ``.tex`` and ``.csv``; returns the paths."""
  out_dir.mkdir(parents=True, exist_ok=True)
  md = out_dir / f"{table.stem}.md"
  tex = out_dir / f"{table.stem}.tex"
  csv_path = out_dir / f"{table.stem}.csv"
  atomic_write_text(md, "\n".join(_md_lines(table)) + "\n")
  atomic_write_text(tex, "\n".join(_tex_lines(table)) + "\n")
  _write_csv(table, csv_path)
  return [md, tex, csv_path]


_MAIN_COLUMNS = (
  _Column("SR", "SR", "SR", "%"),
  _Column("T2T", "T2T", "T2T", "s"),
  _Column("T2T_C", "T2T-C", "T2T-C", "s"),
  _Column("FR", "FR", "FR", "%"),
  _Column("LR", "LR", "LR", "%"),
  _Column("RCR", "RCR", "RCR", "%"),
  _Column("RC_per_trial", "RC/t", "RC/t", "#/trial"),
  _Column("BCR", "BCR", "BCR", "%"),
  _Column("BC_per_trial", "BC/t", "BC/t", "#/trial"),
  _Column("MBC", "MBC", "MBC", "m"),
)
_VELOCITY_COLUMNS = (
  _Column("e_vec", "e_vec", "$e_{\\mathrm{vec}}$", "m/s"),
  _Column("e_spd", "e_spd", "$e_{\\mathrm{spd}}$", "m/s"),
  _Column("e_ang", "e_ang", "$e_{\\mathrm{ang}}$", "deg"),
)
_PERCEPTION_COLUMNS = (
  _Column("e_ball_pos", "e_ball,pos", "$e_{\\mathrm{ball,pos}}$", "m"),
  _Column("e_ball_vel", "e_ball,vel", "$e_{\\mathrm{ball,vel}}$", "m/s"),
  _Column("e_obs_pos", "e_obs,pos", "$e_{\\mathrm{obs,pos}}$", "m"),
  _Column("e_obs_vel", "e_obs,vel", "$e_{\\mathrm{obs,vel}}$", "m/s"),
  _Column("c_fov", "c_fov", "$c_{\\mathrm{fov}}$", "%"),
)


def _source_labels(
  condition: str,
  source: tuple[str, str],
  n_trials: int,
  extra: tuple[tuple[str, str], ...] = (),
) -> tuple[tuple[str, ...], tuple[str, ...]]:
  """(CSV labels, display labels) of one row from ``source`` (key, label)."""
  key, label = source
  return (
    (condition, *(k for k, _ in extra), key, str(n_trials)),
    (condition_label(condition), *(v for _, v in extra), f"{label} (n={n_trials})"),
  )


def _sources(
  summaries: dict[str, dict[str, Any]], strict: dict[str, dict[str, Any]] | None
) -> list[tuple[tuple[str, str], dict[str, dict[str, Any]]]]:
  """Our evaluations, each with its (CSV key, label): the main one, then the
  stricter one when given."""
  sources = [(("ours", "ours"), summaries)]
  if strict is not None:
    sources.append((STRICT_SOURCE, strict))
  return sources


def _paired_rows(
  summaries: dict[str, dict[str, Any]],
  paper: dict[str, dict[str, float | None]],
  columns: tuple[_Column, ...],
  strict: dict[str, dict[str, Any]] | None = None,
) -> tuple[_Row, ...]:
  """For each condition our rows (main, then strict) and the paper's row below."""
  rows: list[_Row] = []
  for condition in _ordered_conditions(list(summaries)):
    for source, table in _sources(summaries, strict):
      ours = table.get(condition, {})
      csv_labels, shown = _source_labels(
        condition, source, int(ours.get("n_trials", 0))
      )
      rows.append(_Row(csv_labels, shown, tuple(ours.get(c.key) for c in columns)))
    csv_labels, shown = _source_labels(
      condition, ("paper", "paper"), PAPER_TRIALS_PER_CONDITION
    )
    paper_summary = paper.get(condition, {})
    rows.append(
      _Row(csv_labels, shown, tuple(paper_summary.get(c.key) for c in columns))
    )
  return tuple(rows)


def _velocity_segments(condition: str) -> tuple[str, ...]:
  """Table 2's segments: one "all" row without obstacles, else the two subsets."""
  return ("all",) if condition == "no_obstacle" else ("unblocked", "blocked")


def _velocity_rows(
  summaries: dict[str, dict[str, Any]],
  strict: dict[str, dict[str, Any]] | None = None,
) -> tuple[_Row, ...]:
  """Table 2 rows: per condition and segment, ours (main, strict) then the paper's."""
  rows: list[_Row] = []
  keys = [c.key for c in _VELOCITY_COLUMNS]
  for condition in _ordered_conditions(list(summaries)):
    for segment in _velocity_segments(condition):
      extra = ((segment, SEGMENT_LABELS[segment]),)
      for source, table in _sources(summaries, strict):
        summary = table.get(condition, {})
        ours = summary.get("velocity", {}).get(segment, {})
        csv_labels, shown = _source_labels(
          condition, source, int(summary.get("n_trials", 0)), extra
        )
        rows.append(_Row(csv_labels, shown, tuple(ours.get(k) for k in keys)))
      paper = PAPER_VELOCITY.get(condition, {}).get(segment, {})
      csv_labels, shown = _source_labels(
        condition, ("paper", "paper"), PAPER_TRIALS_PER_CONDITION, extra
      )
      rows.append(_Row(csv_labels, shown, tuple(paper.get(k) for k in keys)))
  return tuple(rows)


def _common_notes(
  out_of_view: str, strict: bool = False, oracle: tuple[str, ...] = ()
) -> tuple[str, ...]:
  """The notes every results table carries: value sources, out-of-view modes."""
  for mode in (out_of_view, *((STRICT_MODE,) if strict else ())):
    if mode not in OUT_OF_VIEW_MODES:
      raise ValueError(
        f"unknown out-of-view mode {mode!r}; expected one of {list(OUT_OF_VIEW_MODES)}"
      )
  notes = [
    'Rows marked "ours" are this evaluation; rows marked "paper" are the values '
    "printed in the paper. -- means not applicable or nothing to average.",
    f'Out-of-view mode of "ours": `{out_of_view}`: {OUT_OF_VIEW_MODES[out_of_view]}.',
  ]
  if strict:
    notes.append(
      f'Rows marked "{STRICT_SOURCE[1]}": the same policy in mode `{STRICT_MODE}`: '
      f"{OUT_OF_VIEW_MODES[STRICT_MODE]}."
    )
  if tuple(oracle) == (ORACLE_NONE,):
    notes.append(
      "A perception ablation, not the paper's protocol: the control of `--oracle`. "
      "No term was true; at every frame the latent came from the phase-1 encoder "
      "on the module's estimate instead of from the module (`--oracle none`)."
    )
  elif oracle:
    notes.append(
      f"A perception ablation, not the paper's protocol: the policy was given the "
      f"simulator's true {', '.join(oracle)} at every frame (`--oracle`)."
    )
  return tuple(notes)


def write_tables(
  summaries: dict[str, dict[str, Any]],
  out_dir: Path,
  out_of_view: str,
  strict: dict[str, dict[str, Any]] | None = None,
  oracle: tuple[str, ...] = (),
) -> list[Path]:
  """Tables 1-3 (main, velocity, perception) as Markdown, LaTeX and CSV.

  ``summaries`` maps condition keys to :func:`summarize` outputs. Each condition
  gets our row, then (when ``strict`` holds the summaries of the same policy
  evaluated with ``--out-of-view none``) a labelled stricter row, and the paper's
  row beneath. ``out_of_view`` (``none`` or ``ground-truth``) is the main row's
  mode, stated in the Markdown files, as is ``oracle``, the terms of a perception
  ablation (``dribble eval --oracle``). Returns the written paths.
  """
  out_dir = Path(out_dir)
  notes = _common_notes(out_of_view, strict is not None, oracle)
  source = ("condition", "source", "n_trials")
  shown = ("Condition", "Source")
  tables = (
    _Table(
      stem="table1_main",
      title="Table 1: Final-policy main task evaluation",
      tex_label="tab:main_eval_repro",
      csv_label_keys=source,
      label_headers=shown,
      columns=_MAIN_COLUMNS,
      rows=_paired_rows(summaries, PAPER_MAIN, _MAIN_COLUMNS, strict),
      notes=notes,
    ),
    _Table(
      stem="table2_velocity",
      title="Table 2: Velocity-tracking diagnostic",
      tex_label="tab:velocity_eval_repro",
      csv_label_keys=("condition", "segment", "source", "n_trials"),
      label_headers=("Condition", "Segment", "Source"),
      columns=_VELOCITY_COLUMNS,
      rows=_velocity_rows(summaries, strict),
      notes=notes,
    ),
    _Table(
      stem="table3_perception",
      title="Table 3: Perception metrics (steps with the ball in view)",
      tex_label="tab:perception_eval_repro",
      csv_label_keys=source,
      label_headers=shown,
      columns=_PERCEPTION_COLUMNS,
      rows=_paired_rows(summaries, PAPER_PERCEPTION, _PERCEPTION_COLUMNS, strict),
      notes=notes,
    ),
  )
  return [path for table in tables for path in _write_table(table, out_dir)]


def _stages(success_rates: dict[int, dict[str, float | None]]) -> list[int]:
  """The stages of ours and the paper's, in order."""
  return sorted({int(s) for s in success_rates} | set(PAPER_CURRICULUM))


def _stage_rates(
  success_rates: dict[int, dict[str, float | None]],
) -> dict[int, dict[str, float | None]]:
  """``success_rates`` with integer stage keys (JSON turns them into strings)."""
  return {int(stage): dict(rates) for stage, rates in success_rates.items()}


def write_ablation_table(
  success_rates: dict[int, dict[str, float | None]], out_dir: Path
) -> list[Path]:
  """Table 4: success rate [%] per curriculum stage and condition, with the paper's.

  ``success_rates`` maps stage to {condition: SR}. Rows are conditions (ours,
  then the paper's), columns are stages, as in the paper.
  """
  rates = _stage_rates(success_rates)
  stages = _stages(rates)
  columns = tuple(_Column(f"stage_{s}", f"Stage {s}", f"Stage {s}") for s in stages)
  conditions = _ordered_conditions(
    list(dict.fromkeys(c for stage in rates.values() for c in stage))
    or list(CONDITIONS)
  )
  rows: list[_Row] = []
  for condition in conditions:
    label = condition_label(condition)
    for source, table in (("ours", rates), ("paper", PAPER_CURRICULUM)):
      values = tuple(table.get(s, {}).get(condition) for s in stages)
      rows.append(_Row((condition, source), (label, source), values))
  table = _Table(
    stem="table4_curriculum",
    title="Table 4: Success-rate ablation across curriculum stages [%]",
    tex_label="tab:curriculum_success_repro",
    csv_label_keys=("condition", "source"),
    label_headers=("Condition", "Source"),
    columns=columns,
    rows=tuple(rows),
    notes=(
      'Rows marked "ours" are this evaluation; rows marked "paper" are the values '
      "printed in the paper's Table 4. -- means not evaluated.",
    ),
    digits=1,
  )
  return _write_table(table, Path(out_dir))


# --- Plots ------------------------------------------------------------------


def _new_figure(width: float, height: float) -> Figure:
  """A figure on an Agg canvas, independent of pyplot's global state."""
  fig = Figure(figsize=(width, height), layout="constrained")
  FigureCanvasAgg(fig)
  return fig


def _save(fig: Figure, path: Path) -> Path:
  """Writes ``fig`` as PNG at ``path`` (creating its folder)."""
  path = Path(path)
  with atomic_output(path) as tmp:
    fig.savefig(tmp, format="png", dpi=120)
  return path


def plot_outcomes(
  records_by_condition: dict[str, list[TrialRecord]], path: Path
) -> Path:
  """Stacked bars of each condition's outcome shares [% of trials]."""
  conditions = _ordered_conditions(list(records_by_condition))
  if not conditions:
    raise ValueError("plot_outcomes() needs at least one condition")
  fig = _new_figure(1.8 + 1.6 * len(conditions), 4.0)
  ax = fig.add_subplot()
  x = np.arange(len(conditions))
  bottom = np.zeros(len(conditions))
  for outcome in OUTCOMES:
    shares = np.array(
      [
        100.0
        * sum(r["outcome"] == outcome for r in records_by_condition[c])
        / max(len(records_by_condition[c]), 1)
        for c in conditions
      ]
    )
    ax.bar(
      x,
      shares,
      bottom=bottom,
      label=outcome.replace("_", " "),
      color=_OUTCOME_COLORS[outcome],
    )
    bottom += shares
  labels = [
    f"{condition_label(c)}\n(n={len(records_by_condition[c])})" for c in conditions
  ]
  ax.set_xticks(x, labels)
  ax.set_ylim(0, 100)
  ax.set_ylabel("share of trials [%]")
  ax.set_title("Trial outcomes")
  ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), frameon=False)
  return _save(fig, path)


def plot_ablation_heatmap(
  success_rates: dict[int, dict[str, float | None]], path: Path
) -> Path:
  """Heat map of success rate by stage and condition; cells note the paper's value."""
  rates = _stage_rates(success_rates)
  stages = _stages(rates)
  conditions = list(CONDITIONS)
  grid = np.full((len(conditions), len(stages)), np.nan)
  for i, condition in enumerate(conditions):
    for j, stage in enumerate(stages):
      value = rates.get(stage, {}).get(condition)
      grid[i, j] = np.nan if value is None else value
  fig = _new_figure(1.5 + 1.6 * len(stages), 3.6)
  ax = fig.add_subplot()
  image = ax.imshow(grid, vmin=0, vmax=100, cmap="viridis", aspect="auto")
  for i, condition in enumerate(conditions):
    for j, stage in enumerate(stages):
      paper = PAPER_CURRICULUM.get(stage, {}).get(condition)
      text = f"{format_value(grid[i, j], 0)}\n(paper {format_value(paper, 0)})"
      # Dark text on blank (NaN) cells and viridis' bright end, light elsewhere.
      dark = np.isnan(grid[i, j]) or grid[i, j] > 60
      ax.text(j, i, text, ha="center", va="center", color="k" if dark else "w")
  ax.set_xticks(range(len(stages)), [f"Stage {s}" for s in stages])
  ax.set_yticks(range(len(conditions)), [condition_label(c) for c in conditions])
  ax.set_title("Success rate [%] by curriculum stage (ours; paper in brackets)")
  fig.colorbar(image, ax=ax, label="SR [%]")
  return _save(fig, path)


def _outcome_of(data: Any) -> str:
  """The outcome string stored in a trajectory file ("?" when absent)."""
  if "outcome" not in data:
    return "?"
  values = np.asarray(data["outcome"]).reshape(-1)
  return str(values[0]) if values.size else "?"


def _draw_trajectory(ax: Any, path: Path) -> None:
  """One top-down panel: robot, ball and obstacle paths, target and its circle."""
  with np.load(path, allow_pickle=False) as data:
    robot = np.asarray(data["robot_xy"], dtype=float)
    ball = np.asarray(data["ball_xy"], dtype=float)
    obstacle = np.asarray(data["obstacle_xy"], dtype=float)
    target = np.asarray(data["target_xy"], dtype=float).reshape(2)
    outcome = _outcome_of(data)
  ax.plot(robot[:, 0], robot[:, 1], color="tab:blue", lw=1.2, label="robot")
  ax.plot(ball[:, 0], ball[:, 1], color="tab:orange", lw=1.2, label="ball")
  ax.plot(robot[:1, 0], robot[:1, 1], "o", color="tab:blue", ms=4)
  ax.plot(ball[:1, 0], ball[:1, 1], "o", color="tab:orange", ms=4)
  # NaN rows mean no obstacle at that step; matplotlib leaves gaps there.
  if obstacle.size and np.isfinite(obstacle).all(axis=-1).any():
    ax.plot(obstacle[:, 0], obstacle[:, 1], color="tab:red", lw=1.2, label="obstacle")
    first = obstacle[np.isfinite(obstacle).all(axis=-1)][0]
    ax.plot(first[0], first[1], "s", color="tab:red", ms=4)
  ax.add_patch(
    Circle(tuple(target), SUCCESS_RADIUS_M, fill=False, ls="--", color="tab:green")
  )
  ax.plot(target[0], target[1], "*", color="tab:green", ms=12, label="target")
  ax.set_aspect("equal", adjustable="datalim")
  ax.set_title(f"{path.stem}: {outcome}", fontsize=9)
  ax.set_xlabel("x [m]")
  ax.set_ylabel("y [m]")


def plot_trajectories(traj_files: list[Path], path: Path) -> Path:
  """Top-down paths of up to ``MAX_TRAJECTORY_PANELS`` trials, one subplot each."""
  files = [Path(f) for f in traj_files][:MAX_TRAJECTORY_PANELS]
  if not files:
    raise ValueError("plot_trajectories() needs at least one .npz file")
  ncols = min(3, len(files))
  nrows = math.ceil(len(files) / ncols)
  fig = _new_figure(3.6 * ncols, 3.4 * nrows + 0.4)
  axes = [fig.add_subplot(nrows, ncols, i + 1) for i in range(len(files))]
  for ax, traj in zip(axes, files, strict=True):
    _draw_trajectory(ax, traj)
  # One legend for all panels; the first may lack an obstacle, so merge them all.
  legend: dict[str, Any] = {}
  for ax in axes:
    for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
      legend.setdefault(label, handle)
  fig.legend(
    list(legend.values()), list(legend), loc="outside lower center", ncols=len(legend)
  )
  return _save(fig, path)


# --- Report -----------------------------------------------------------------


def _require(path: Path) -> Path:
  """``path`` if it exists; otherwise a FileNotFoundError saying how to make it."""
  if not path.is_file():
    raise MissingInputError(
      f"{path} not found; produce the evaluation directory with "
      f"`dribble eval CHECKPOINT --out {path.parent}`"
    )
  return path


def load_trials(path: Path) -> list[TrialRecord]:
  """The records of a ``trials.jsonl`` (see :func:`records.read_records`)."""
  return read_records(Path(path))


def group_by_condition(
  records: list[TrialRecord],
) -> dict[str, list[TrialRecord]]:
  """Records grouped by their ``condition``, in the paper's condition order."""
  groups: dict[str, list[TrialRecord]] = {}
  for record in records:
    groups.setdefault(str(record["condition"]), []).append(record)
  return {c: groups[c] for c in _ordered_conditions(list(groups))}


def _trajectory_condition(path: Path) -> str | None:
  """A trajectory file's condition: its name's prefix, else a stored array."""
  # Longest key first so a key that prefixes another cannot steal its files.
  for condition in sorted(CONDITIONS, key=len, reverse=True):
    if path.stem.startswith(condition):
      return condition
  with np.load(path, allow_pickle=False) as data:
    if "condition" in data:
      return str(np.asarray(data["condition"]).reshape(-1)[0])
  return None


def _pick_trajectories(traj_dir: Path) -> list[Path]:
  """The first few trajectory files per condition, in the paper's order."""
  by_condition: dict[str | None, list[Path]] = {}
  for path in sorted(traj_dir.glob("*.npz")):
    by_condition.setdefault(_trajectory_condition(path), []).append(path)
  known = _ordered_conditions([c for c in by_condition if c is not None])
  keys: list[str | None] = [*known, *([None] if None in by_condition else [])]
  return [p for key in keys for p in by_condition[key][:TRAJECTORIES_PER_CONDITION]]


@dataclass(frozen=True)
class _Evaluation:
  """One evaluation directory read back: its protocol, records and summaries."""

  protocol: dict[str, Any]
  groups: dict[str, list[TrialRecord]]
  summaries: dict[str, dict[str, Any]]


def _read_evaluation(eval_dir: Path) -> _Evaluation:
  """The records of ``eval_dir`` grouped and summarised, with its protocol."""
  records = load_trials(_require(eval_dir / "trials.jsonl"))
  protocol = json.loads(_require(eval_dir / "protocol.json").read_text())
  if not records:
    raise BadRecordsError(f"{eval_dir / 'trials.jsonl'} holds no finished trials")
  if "out_of_view" not in protocol:
    raise BadRecordsError(f"{eval_dir / 'protocol.json'} lacks the 'out_of_view' mode")
  horizon_s = float(protocol.get("horizon_s", HORIZON_S))
  groups = group_by_condition(records)
  summaries = {c: summarize(rs, horizon_s=horizon_s) for c, rs in groups.items()}
  return _Evaluation(protocol, groups, summaries)


def _check_strict(main: _Evaluation, strict: _Evaluation, strict_dir: Path) -> None:
  """Refuse a strict companion of another mode or another checkpoint."""
  mode = strict.protocol["out_of_view"]
  if mode != STRICT_MODE:
    raise BadRecordsError(
      f"{strict_dir} was evaluated with --out-of-view {mode}, not {STRICT_MODE}: "
      f"the strict rows need `dribble eval CHECKPOINT --out-of-view {STRICT_MODE}`."
    )
  sha = "checkpoint_sha256"
  if strict.protocol.get("oracle", []) != main.protocol.get("oracle", []):
    raise BadRecordsError(
      f"{strict_dir} was given other true terms (--oracle) than the main records."
    )
  if strict.protocol.get(sha) != main.protocol.get(sha):
    raise BadRecordsError(
      f"{strict_dir} evaluates another checkpoint: the strict rows must come "
      "from the same policy as the main ones."
    )


def _stated_mode(protocol: dict[str, Any]) -> str:
  """The out-of-view mode the tables state: the recorded one for a deployable
  policy; for any other the mode changes nothing, so the tables say so."""
  if protocol.get("policy", "deployable") != "deployable":
    return NOT_VISUAL_MODE
  return str(protocol["out_of_view"])


def build_report(eval_dir: Path, strict_dir: Path | None = None) -> list[Path]:
  """Summaries, Tables 1-3 and plots of an evaluation directory.

  Reads ``trials.jsonl`` and ``protocol.json`` (which gives ``out_of_view`` and,
  optionally, ``horizon_s``), writes ``summary.json``, the tables,
  ``outcomes.png`` and, when ``trajectories/*.npz`` exist, ``trajectories.png``
  (the first few per condition). ``strict_dir``, an evaluation of the same policy
  with ``--out-of-view none``, adds the stricter "ours, strict" rows and
  ``summary_strict.json``. Returns the written paths.
  """
  eval_dir = Path(eval_dir)
  main = _read_evaluation(eval_dir)
  strict = None
  if strict_dir is not None:
    strict = _read_evaluation(Path(strict_dir))
    _check_strict(main, strict, Path(strict_dir))
  summary_path = eval_dir / "summary.json"
  atomic_write_text(summary_path, json.dumps(main.summaries, indent=2) + "\n")
  written = [summary_path]
  if strict is not None:
    strict_path = eval_dir / "summary_strict.json"
    atomic_write_text(strict_path, json.dumps(strict.summaries, indent=2) + "\n")
    written.append(strict_path)
  written += write_tables(
    main.summaries,
    eval_dir,
    _stated_mode(main.protocol),
    strict.summaries if strict is not None else None,
    tuple(main.protocol.get("oracle", ())),
  )
  written.append(plot_outcomes(main.groups, eval_dir / "outcomes.png"))
  trajectories = _pick_trajectories(eval_dir / "trajectories")
  if trajectories:
    written.append(plot_trajectories(trajectories, eval_dir / "trajectories.png"))
  return written


def report(cfg: ReportConfig) -> list[Path]:
  """`dribble report`: the tables and plots of ``cfg.eval_dir`` (with the strict
  rows of ``cfg.strict``); returns the written paths."""
  return build_report(cfg.eval_dir, strict_dir=cfg.strict)
