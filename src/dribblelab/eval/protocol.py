"""The paper's evaluation protocol: 3 conditions x seeds x trials, one env per trial.

Each trial's scene comes from a generator seeded by (condition, seed, trial) alone
(:func:`trial_scene`), so every policy meets the same scenes. Trials run with no
randomness beyond the scene: the play variant of each condition has no
observation noise. Each finished trial is appended to ``trials.jsonl`` at once;
a rerun skips the trials already there.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from dribblelab.configs import EvalConfig
from dribblelab.errors import DribbleError
from dribblelab.eval.policies import BaselinePolicy, EvalPolicy, load_policy
from dribblelab.eval.records import append_record, read_records
from dribblelab.sim import resolve_backend
from dribblelab.spec import BALL_POS, BALL_VEL, OBSTACLE_POS, OBSTACLE_VEL, SEGMENTS
from dribblelab.spec import CONDITIONS as ALL_CONDITIONS
from dribblelab.tasks.dribble.mdp import geometry, metrics
from dribblelab.tasks.dribble.mdp.scene_sampler import (
  SceneBatch,
  trial_scene,
  trial_seed,
)
from dribblelab.tasks.dribble.stages import CONDITIONS, EPISODE_LENGTH_S, SUCCESS_RADIUS
from dribblelab.train.checkpoints import file_sha256

MOVING_BALL_SPEED = 0.05
"""Below this ball speed (m/s) the angular error e_ang is undefined and skipped."""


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
  if cfg.out_of_view not in ("none", "ground-truth"):
    raise DribbleError(f"--out-of-view {cfg.out_of_view}: choose none or ground-truth.")


def protocol_identity(
  cfg: EvalConfig, description: dict[str, Any], sim: str
) -> dict[str, Any]:
  """What must match for records to be pooled in one folder: the same policy, the
  same protocol, the same physics backend (``sim``, resolved)."""
  return {
    "policy": description["policy"],
    "sim": sim,
    "checkpoint_sha256": file_sha256(cfg.checkpoint) if cfg.checkpoint else None,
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


@dataclass
class TrialAccumulator:
  """Per-trial sums for one env slot."""

  condition: str
  seed: int
  trial: int
  obstacle_present: bool
  steps: int = 0
  robot_contacts: int = 0
  ball_contacts: int = 0
  robot_touching: bool = False
  ball_touching: bool = False
  min_clearance: float = math.inf
  velocity: dict[str, dict[str, float]] = field(
    default_factory=lambda: {
      s: {"e_vec_sum": 0.0, "e_spd_sum": 0.0, "n": 0, "e_ang_sum": 0.0, "n_ang": 0}
      for s in SEGMENTS
    }
  )
  perception: dict[str, float] = field(
    default_factory=lambda: {
      "e_ball_pos_sum": 0.0,
      "e_ball_vel_sum": 0.0,
      "n_in_view": 0,
      "n_estimated": 0,
      "e_obs_pos_sum": 0.0,
      "e_obs_vel_sum": 0.0,
      "n_obs_in_view": 0,
      "n_obs_estimated": 0,
      "n_steps": 0,
    }
  )
  trajectory: list[list[float]] | None = None

  def record(self, outcome: str, step_dt: float) -> dict[str, Any]:
    time_s = self.steps * step_dt
    return {
      "condition": self.condition,
      "seed": self.seed,
      "trial": self.trial,
      "outcome": outcome,
      "episode_time_s": time_s,
      "time_to_target_s": time_s if outcome == "success" else None,
      "obstacle_present": self.obstacle_present,
      "robot_obstacle_contacts": self.robot_contacts,
      "ball_obstacle_contacts": self.ball_contacts,
      "min_ball_obstacle_clearance_m": self.min_clearance
      if self.obstacle_present
      else None,
      "velocity": self.velocity,
      "perception": self.perception,
    }


@dataclass
class StepSignals:
  """Everything one step contributes to the records, [B] or [B, k] on the CPU."""

  robot_contact: torch.Tensor
  ball_contact: torch.Tensor
  clearance: torch.Tensor
  blocked: torch.Tensor
  in_view: torch.Tensor
  e_vec: torch.Tensor
  e_spd: torch.Tensor
  e_ang: torch.Tensor
  ang_defined: torch.Tensor
  truth: torch.Tensor
  """The privileged observation (ball pos, vel, obstacle pos, vel, present)."""
  positions: torch.Tensor
  """[B, 8]: env-local robot xy, ball xy, obstacle xy, target xy."""


def measure(env, truth: torch.Tensor, in_view: torch.Tensor) -> StepSignals:
  """Signals of the step just taken. ``truth`` (the privileged observation) and
  ``in_view`` are those of the frame the policy acted on, so perception errors
  compare an estimate with the state it estimates."""
  term = geometry.target_term(env)
  ball_vel = geometry.ball(env).data.root_link_lin_vel_w[:, :2]
  cmd = term.ball_cmd_w
  speed, speed_cmd = ball_vel.norm(dim=-1), cmd.norm(dim=-1)
  cosine = (ball_vel * cmd).sum(-1) / (speed * speed_cmd).clamp(min=1e-9)
  origin = env.scene.env_origins[:, :2]
  positions = torch.cat(
    [
      geometry.robot(env).data.root_link_pos_w[:, :2] - origin,
      geometry.ball(env).data.root_link_pos_w[:, :2] - origin,
      term.obstacle_xy_w - origin,
      term.target_w - origin,
    ],
    dim=-1,
  )
  signals = StepSignals(
    robot_contact=metrics.robot_obstacle_contact(env) > 0,
    ball_contact=metrics.ball_obstacle_contact(env) > 0,
    clearance=metrics.ball_obstacle_clearance(env),
    blocked=metrics.blocked(env) > 0,
    in_view=in_view,
    e_vec=(ball_vel - cmd).norm(dim=-1),
    e_spd=(speed - speed_cmd).abs(),
    e_ang=torch.rad2deg(torch.acos(cosine.clamp(-1.0, 1.0))),
    ang_defined=(speed >= MOVING_BALL_SPEED) & (speed_cmd > 0),
    truth=truth,
    positions=positions,
  )
  return StepSignals(**{k: v.detach().cpu() for k, v in vars(signals).items()})


def accumulate(acc: TrialAccumulator, s: StepSignals, i: int, estimates) -> None:
  acc.steps += 1
  robot_contact, ball_contact = bool(s.robot_contact[i]), bool(s.ball_contact[i])
  acc.robot_contacts += int(robot_contact and not acc.robot_touching)
  acc.ball_contacts += int(ball_contact and not acc.ball_touching)
  acc.robot_touching, acc.ball_touching = robot_contact, ball_contact
  if acc.obstacle_present:
    acc.min_clearance = min(acc.min_clearance, float(s.clearance[i]))
  segments = ["all"]
  if acc.obstacle_present:
    segments.append("blocked" if bool(s.blocked[i]) else "unblocked")
  for name in segments:
    seg = acc.velocity[name]
    seg["e_vec_sum"] += float(s.e_vec[i])
    seg["e_spd_sum"] += float(s.e_spd[i])
    seg["n"] += 1
    if bool(s.ang_defined[i]):
      seg["e_ang_sum"] += float(s.e_ang[i])
      seg["n_ang"] += 1
  p = acc.perception
  p["n_steps"] += 1
  if bool(s.in_view[i]):
    p["n_in_view"] += 1
    p["n_obs_in_view"] += int(acc.obstacle_present)
    if estimates is not None:
      truth = s.truth[i]
      p["n_estimated"] += 1
      p["e_ball_pos_sum"] += float(
        (estimates.ball_pos[i].cpu() - truth[BALL_POS]).norm()
      )
      p["e_ball_vel_sum"] += float(
        (estimates.ball_vel[i].cpu() - truth[BALL_VEL]).norm()
      )
      if acc.obstacle_present:
        p["n_obs_estimated"] += 1
        p["e_obs_pos_sum"] += float(
          (estimates.obstacle_pos[i].cpu() - truth[OBSTACLE_POS]).norm()
        )
        p["e_obs_vel_sum"] += float(
          (estimates.obstacle_vel[i].cpu() - truth[OBSTACLE_VEL]).norm()
        )
  if acc.trajectory is not None:
    acc.trajectory.append(s.positions[i].tolist())


OUTCOME_TERMS = (("success", "success"), ("fall", "fall"), ("ball_lost", "ball_lost"))


def outcome_of(env, i: int) -> str:
  """The first termination that fired for env i; a timeout otherwise."""
  for name, outcome in OUTCOME_TERMS:
    if bool(env.termination_manager.get_term(name)[i]):
      return outcome
  return "timeout"


def save_trajectory(directory: Path, acc: TrialAccumulator, outcome: str) -> None:
  assert acc.trajectory is not None
  arr = np.asarray(acc.trajectory, dtype=np.float32)
  obstacle = arr[:, 4:6] if acc.obstacle_present else np.full_like(arr[:, 4:6], np.nan)
  directory.mkdir(parents=True, exist_ok=True)
  np.savez(
    directory / f"{acc.condition}_s{acc.seed}_t{acc.trial}.npz",
    robot_xy=arr[:, 0:2],
    ball_xy=arr[:, 2:4],
    obstacle_xy=obstacle,
    target_xy=arr[0, 6:8],
    outcome=np.array(outcome),
  )


def build_eval_env(
  condition: str,
  num_envs: int,
  device: str,
  vision: bool,
  video: bool = False,
  sim: str = "auto",
):
  """The play variant of a condition (no observation noise), with manual resets,
  on physics backend ``sim``."""
  import mjlab.tasks  # noqa: F401

  from dribblelab.sim.env import make_env
  from dribblelab.tasks.dribble.env_cfg import make_dribble_env_cfg

  cfg = make_dribble_env_cfg(
    CONDITIONS[condition], vision=vision, play=True, video=video
  )
  cfg.scene.num_envs = num_envs
  cfg.auto_reset = False  # the step that ends a trial is measured before any reset
  cfg.seed = 0
  return make_env(cfg, device, sim)


def run_condition(
  env,
  policy: EvalPolicy,
  condition: str,
  pending: list[tuple[int, int]],
  records_path: Path,
  trajectory_dir: Path,
  trajectory_trials: int,
  recorder=None,
  trajectory_seed: int = 0,
) -> None:
  """Run the pending (seed, trial) pairs of one condition, one env per trial; the
  first ``trajectory_trials`` trials of seed ``trajectory_seed`` save their
  trajectories."""
  params = CONDITIONS[condition]
  term = env.command_manager.get_term("target")
  slots: list[TrialAccumulator | None] = [None] * env.num_envs
  queue = list(pending)
  progress = tqdm(total=len(pending), desc=condition, unit="trial")

  def assign(env_ids: list[int]) -> dict[str, torch.Tensor]:
    scenes, fill, noise_seeds = [], [], []
    for env_id in env_ids:
      if queue:
        seed, trial = queue.pop(0)
        scenes.append(trial_scene(params, condition, seed, trial))
        noise_seeds.append(trial_seed(f"{condition}/noise", seed, trial))
        fill.append(env_id)
        slots[env_id] = TrialAccumulator(
          condition,
          seed,
          trial,
          obstacle_present=params.obstacle_mode != "absent",
          trajectory=[]
          if seed == trajectory_seed and trial < trajectory_trials
          else None,
        )
      else:
        slots[env_id] = None
    if fill:
      term.set_next_scenes(torch.tensor(fill), SceneBatch.cat(scenes))
      if isinstance(policy, BaselinePolicy):
        policy.seed_trials(fill, noise_seeds)
    ids = torch.tensor(env_ids, device=env.device)
    obs, _ = env.reset(env_ids=ids)
    policy.reset(ids)
    return obs

  env.reset()
  obs = assign(list(range(env.num_envs)))
  while any(slot is not None for slot in slots):
    in_view = metrics.ball_in_view(env) > 0
    truth = obs["privileged"].clone()
    actions = policy.act(obs, in_view)
    estimates = policy.estimates()
    obs, _, terminated, timed_out, _ = env.step(actions.to(env.device))
    signals = measure(env, truth, in_view)
    if recorder is not None:
      recorder.capture(env, obs, slots)
    done = (terminated | timed_out).cpu()
    for i, acc in enumerate(slots):
      if acc is None:
        continue
      accumulate(acc, signals, i, estimates)
      if bool(done[i]):
        outcome = outcome_of(env, i)
        append_record(records_path, acc.record(outcome, env.step_dt))
        if acc.trajectory is not None:
          save_trajectory(trajectory_dir, acc, outcome)
        if recorder is not None:
          recorder.finish(i, acc, outcome)
        progress.update(1)
    # Manual resets (auto_reset is off): every ended env, running a trial or
    # idling, is reset into the next pending trial or left idle.
    ended = [i for i in range(env.num_envs) if bool(done[i])]
    if ended:
      obs = assign(ended)
  progress.close()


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
  seeds = range(cfg.first_seed, cfg.first_seed + cfg.seeds)
  wanted = [(s, t) for s in seeds for t in range(cfg.trials)]
  for condition in cfg.conditions:
    done = {
      (r["seed"], r["trial"])
      for r in read_records(records_path, repair=True)
      if r["condition"] == condition
    }
    pending = [pair for pair in wanted if pair not in done]
    if not pending:
      print(
        f"[dribble] {condition}: all {len(wanted)} trials already in {records_path}"
      )
      continue
    vision = description["policy"] == "deployable"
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
      _write_protocol(out, cfg, identity, description)
      recorder = None
      if cfg.video > 0:
        from dribblelab.eval.frames import TrialVideoRecorder

        recorder = TrialVideoRecorder(out / "videos", condition, cfg.video, env)
      run_condition(
        env,
        policy,
        condition,
        pending,
        records_path,
        out / "trajectories",
        cfg.trajectories,
        recorder,
        trajectory_seed=cfg.first_seed,
      )
    finally:
      env.close()
  return out


def _write_protocol(
  out: Path, cfg: EvalConfig, identity: dict, description: dict
) -> None:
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
