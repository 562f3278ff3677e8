"""The paper's evaluation protocol: 3 conditions x seeds x trials, one env per trial.

This module says what an evaluation is (its options, checked; its identity, which
a folder's records must share; ``protocol.json``) and runs it condition by
condition. Every policy meets the same scenes (see :mod:`dribblelab.eval.rollout`),
and trials run with no randomness beyond the scene: the play variant of each
condition has no observation noise. Each finished trial is appended to
``trials.jsonl`` at once; a rerun skips the trials already there.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from dribblelab.arguments import require_writable_dir
from dribblelab.checkpoints import file_sha256
from dribblelab.configs import EvalConfig, require_out_of_view
from dribblelab.console import EVAL_LOG_NAME, append_log, captured_stdout
from dribblelab.device import resolve_device
from dribblelab.errors import DribbleError
from dribblelab.eval.frames import TrialVideoRecorder
from dribblelab.eval.policies import describe_policy, load_policy
from dribblelab.eval.records import Outcome, read_records
from dribblelab.eval.rollout import TrialObserver, build_eval_env, run_trials
from dribblelab.eval.trials import RecordWriter, TrialAccumulator
from dribblelab.files import OutputLock, atomic_write_text
from dribblelab.sim import resolve_backend
from dribblelab.spec import CONDITIONS as ALL_CONDITIONS
from dribblelab.spec import IDENTITY_DEFAULTS, ORACLE_NONE, PRIVILEGED_LAYOUT
from dribblelab.tasks.dribble.stages import CONDITIONS, EPISODE_LENGTH_S, SUCCESS_RADIUS


def resolve_out(cfg: EvalConfig) -> Path:
  if cfg.out is not None:
    return cfg.out
  if cfg.checkpoint is None:
    return Path("eval") / cfg.policy
  return cfg.checkpoint.parent / "eval"


def validate(cfg: EvalConfig) -> None:
  unknown = [c for c in cfg.conditions if c not in ALL_CONDITIONS]
  if unknown:
    raise DribbleError(
      f"unknown condition(s) {', '.join(unknown)}: choose from {', '.join(ALL_CONDITIONS)}."
    )
  if not cfg.conditions:
    raise DribbleError("--condition is empty: name at least one condition.")
  for name in ("seeds", "trials", "num_envs"):
    if getattr(cfg, name) <= 0:
      raise DribbleError(
        f"--{name.replace('_', '-')} must be positive, got {getattr(cfg, name)}."
      )
  if cfg.first_seed < 0:
    raise DribbleError(f"--first-seed must be >= 0, got {cfg.first_seed}.")
  require_out_of_view(cfg.out_of_view)
  unknown = [t for t in cfg.oracle if t not in (*PRIVILEGED_LAYOUT, ORACLE_NONE)]
  if unknown:
    raise DribbleError(
      f"--oracle {' '.join(unknown)}: choose from {', '.join(PRIVILEGED_LAYOUT)}, "
      f"or {ORACLE_NONE} alone."
    )
  if ORACLE_NONE in cfg.oracle and len(cfg.oracle) > 1:
    raise DribbleError(
      f"--oracle {' '.join(cfg.oracle)}: '{ORACLE_NONE}' means no true term, so it "
      "stands alone; drop it or the terms."
    )


def protocol_identity(
  cfg: EvalConfig, description: dict[str, Any], sim: str
) -> dict[str, Any]:
  """What must match for records to be pooled in one folder: the same policy, the
  same protocol, the same physics backend (``sim``, resolved). The checkpoint is
  the one the policy was loaded from, so a shipped policy is pinned too."""
  checkpoint = description.get("checkpoint")
  return {
    "policy": description["policy"],
    "sim": sim,
    "checkpoint_sha256": file_sha256(Path(checkpoint)) if checkpoint else None,
    "out_of_view": cfg.out_of_view,
    "oracle": sorted(cfg.oracle),
    "command_bend_m": cfg.command_bend,
    "horizon_s": EPISODE_LENGTH_S,
  }


def check_protocol(out: Path, identity: dict[str, Any]) -> None:
  """Refuse to mix records of another policy or protocol into ``out``."""
  path = out / "protocol.json"
  if not path.is_file() or not read_records(out / "trials.jsonl"):
    return
  existing = json.loads(path.read_text())
  for key, value in identity.items():
    if existing.get(key, IDENTITY_DEFAULTS.get(key)) != value:
      raise DribbleError(
        f"'{out}' holds records with {key}={existing.get(key)!r}, not {value!r}: "
        "evaluate into another --out folder (its records are left untouched)."
      )


def pending_trials(
  cfg: EvalConfig, condition: str, records_path: Path
) -> list[tuple[int, int]]:
  """The (seed, trial) pairs of ``condition`` not yet in ``records_path``; a torn
  last record (a run killed mid-write) is cut off first."""
  done = {
    (r["seed"], r["trial"])
    for r in read_records(records_path, repair=True)
    if r["condition"] == condition
  }
  seeds = range(cfg.first_seed, cfg.first_seed + cfg.seeds)
  wanted = [(s, t) for s in seeds for t in range(cfg.trials)]
  return [pair for pair in wanted if pair not in done]


@dataclass(frozen=True)
class _Evaluation:
  """What every batch of one evaluation shares."""

  cfg: EvalConfig
  out: Path
  data: dict[str, Any] | None
  description: dict[str, Any]
  identity: dict[str, Any]
  device: str
  sim: str


def evaluate(cfg: EvalConfig) -> Path:
  """Run the protocol; returns the output folder (records, protocol.json)."""
  validate(cfg)
  device = resolve_device(cfg.device)
  sim = resolve_backend(cfg.sim, device)
  out = resolve_out(cfg)
  if cfg.out is None:  # a default the argument check could not see
    require_writable_dir(out, "--out (default)")
  records_path = out / "trials.jsonl"
  data, description = describe_policy(cfg.checkpoint, cfg.policy)
  if cfg.oracle and description["policy"] != "deployable":
    raise DribbleError(
      f"--oracle gives a deployable policy part of the truth, but this policy is "
      f"{description['policy']}: drop --oracle or evaluate a distilled checkpoint."
    )
  if cfg.command_bend > 0.0 and description["policy"] in ("random", "zero"):
    raise DribbleError(
      f"--command-bend bends the command an actor is told, but --policy "
      f"{description['policy']} has no actor: drop --command-bend or evaluate a "
      "checkpoint."
    )
  identity = protocol_identity(cfg, description, sim)
  check_protocol(out, identity)  # before anything is written
  # One evaluation per folder: a second one started into it refuses here, and the
  # first one's records stay as it writes them.
  with OutputLock(out, "--out"):
    run = _Evaluation(cfg, out, data, description, identity, device, sim)
    filmed = set(filmed_trials(cfg))
    for condition in cfg.conditions:
      pending = pending_trials(cfg, condition, records_path)
      if not pending:
        print(
          f"[dribble] {condition}: all {cfg.seeds * cfg.trials} trials already in "
          f"{records_path}"
        )
        continue
      progress = tqdm(total=len(pending), desc=condition, unit="trial")
      # The filmed trials get an env of their own: Warp renders the video camera of
      # every env of a batch, on one CPU thread a few tenths of a second per frame.
      for trials, video in (
        ([p for p in pending if p not in filmed], False),
        ([p for p in pending if p in filmed], True),
      ):
        if trials:
          _run_batch(run, condition, trials, video, progress)
      progress.close()
  return out


def filmed_trials(cfg: EvalConfig) -> list[tuple[int, int]]:
  """The (seed, trial) pairs that ``--video`` films: the first trials of the first
  seed."""
  return [(cfg.first_seed, t) for t in range(min(cfg.video, cfg.trials))]


def _run_batch(
  run: _Evaluation,
  condition: str,
  trials: list[tuple[int, int]],
  video: bool,
  progress: tqdm,
) -> None:
  """Roll out ``trials`` of one condition in an env built for them; ``video``
  films every one of them."""
  cfg = run.cfg
  with captured_stdout(cfg.verbose) as tables:
    env = build_eval_env(
      condition,
      min(cfg.num_envs, len(trials)),
      run.device,
      vision=run.description["policy"] == "deployable",
      video=video,
      sim=run.sim,
    )
  try:
    policy = load_policy(
      run.data, run.description, env, cfg.out_of_view, cfg.oracle, cfg.command_bend
    )
    run.out.mkdir(parents=True, exist_ok=True)
    append_log(run.out / EVAL_LOG_NAME, tables.getvalue())
    write_protocol(run.out, cfg, run.identity, run.description)
    observers: list[TrialObserver] = [
      RecordWriter(run.out / "trials.jsonl", run.out / "trajectories", env.step_dt)
    ]
    if video:
      observers.append(TrialVideoRecorder(run.out / "videos", condition, trials, env))
    observers.append(_Progress(progress))
    run_trials(
      env,
      policy,
      condition,
      trials,
      observers,
      trajectories=trajectory_trials(cfg),
    )
  finally:
    env.close()


def trajectory_trials(cfg: EvalConfig) -> set[tuple[int, int]]:
  """The (seed, trial) pairs whose trajectories are kept: the condition's first
  ``cfg.trajectories`` trials in seed order, so asking for more than one seed's
  trials takes the next seeds' too."""
  count = min(cfg.trajectories, cfg.seeds * cfg.trials)
  return {(cfg.first_seed + k // cfg.trials, k % cfg.trials) for k in range(count)}


class _Progress:
  """A rollout observer that counts finished trials on a progress bar."""

  def __init__(self, bar: tqdm) -> None:
    self.bar = bar

  def capture(self, env, obs, slots) -> None:
    del env, obs, slots

  def finish(self, env_index: int, acc: TrialAccumulator, outcome: Outcome) -> None:
    del env_index, acc, outcome
    self.bar.update(1)


def write_protocol(
  out: Path, cfg: EvalConfig, identity: dict, description: dict
) -> None:
  """``protocol.json``: the identity, the policy and the protocol's parameters."""
  protocol = {
    **identity,
    **description,
    "seeds": cfg.seeds,
    "first_seed": cfg.first_seed,
    "trials": cfg.trials,
    # Outcomes depend on how many trials share a batch (floating-point order), so
    # `dribble compare` pairs only evaluations of one batch size.
    "num_envs": cfg.num_envs,
    "conditions": list(cfg.conditions),
    "success_radius_m": SUCCESS_RADIUS,
    "ball_lost_distance_m": {
      c: CONDITIONS[c].ball_lost_distance for c in cfg.conditions
    },
  }
  atomic_write_text(out / "protocol.json", json.dumps(protocol, indent=2) + "\n")
