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
from pathlib import Path
from typing import Any

from tqdm import tqdm

from dribblelab.configs import EvalConfig, require_out_of_view
from dribblelab.console import EVAL_LOG_NAME, append_log, captured_stdout
from dribblelab.errors import DribbleError
from dribblelab.eval.policies import load_policy
from dribblelab.eval.records import Outcome, read_records
from dribblelab.eval.rollout import TrialObserver, build_eval_env, run_trials
from dribblelab.eval.trials import RecordWriter, TrialAccumulator
from dribblelab.sim import resolve_backend
from dribblelab.spec import CONDITIONS as ALL_CONDITIONS
from dribblelab.tasks.dribble.stages import CONDITIONS, EPISODE_LENGTH_S, SUCCESS_RADIUS
from dribblelab.train.checkpoints import file_sha256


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
    "horizon_s": EPISODE_LENGTH_S,
  }


def check_protocol(out: Path, identity: dict[str, Any]) -> None:
  """Refuse to mix records of another policy or protocol into ``out``."""
  path = out / "protocol.json"
  if not path.is_file() or not read_records(out / "trials.jsonl"):
    return
  existing = json.loads(path.read_text())
  for key, value in identity.items():
    if existing.get(key) != value:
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


def evaluate(cfg: EvalConfig) -> Path:
  """Run the protocol; returns the output folder (records, protocol.json)."""
  from dribblelab.device import resolve_device
  from dribblelab.eval.policies import describe_policy

  validate(cfg)
  device = resolve_device(cfg.device)
  sim = resolve_backend(cfg.sim, device)
  out = resolve_out(cfg)
  records_path = out / "trials.jsonl"
  data, description = describe_policy(cfg.checkpoint, cfg.policy)
  identity = protocol_identity(cfg, description, sim)
  check_protocol(out, identity)  # before anything is written
  for condition in cfg.conditions:
    pending = pending_trials(cfg, condition, records_path)
    if not pending:
      print(
        f"[dribble] {condition}: all {cfg.seeds * cfg.trials} trials already in "
        f"{records_path}"
      )
      continue
    vision = description["policy"] == "deployable"
    with captured_stdout(cfg.verbose) as tables:
      env = build_eval_env(
        condition,
        min(cfg.num_envs, len(pending)),
        device,
        vision,
        video=cfg.video > 0,
        sim=sim,
      )
    try:
      policy = load_policy(data, description, env, cfg.out_of_view)
      out.mkdir(parents=True, exist_ok=True)
      append_log(out / EVAL_LOG_NAME, tables.getvalue())
      write_protocol(out, cfg, identity, description)
      progress = tqdm(total=len(pending), desc=condition, unit="trial")
      run_trials(
        env,
        policy,
        condition,
        pending,
        _observers(cfg, out, condition, env, progress),
        trajectories={(cfg.first_seed, t) for t in range(cfg.trajectories)},
      )
      progress.close()
    finally:
      env.close()
  return out


def _observers(
  cfg: EvalConfig, out: Path, condition: str, env, progress: tqdm
) -> list[TrialObserver]:
  """Records and trajectories, the first ``cfg.video`` trials of the first seed as
  MP4s, then the progress bar."""
  observers: list[TrialObserver] = [
    RecordWriter(out / "trials.jsonl", out / "trajectories", env.step_dt)
  ]
  if cfg.video > 0:
    from dribblelab.eval.frames import TrialVideoRecorder

    trials = [(cfg.first_seed, t) for t in range(cfg.video)]
    observers.append(TrialVideoRecorder(out / "videos", condition, trials, env))
  observers.append(_Progress(progress))
  return observers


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
    "conditions": list(cfg.conditions),
    "success_radius_m": SUCCESS_RADIUS,
    "ball_lost_distance_m": {
      c: CONDITIONS[c].ball_lost_distance for c in cfg.conditions
    },
  }
  (out / "protocol.json").write_text(json.dumps(protocol, indent=2) + "\n")
