"""Does the walker walk? Fixed velocity commands, tracking error and falls, a video.

Each env holds one command for the whole check: a speed in a direction near
forward, held in the heading frame as most training envs hold it (the check of a
forward gait; turning is stage 0's job). The error is the planar speed error in m/s
averaged over the steps after a settling time, the fall rate the share of envs that
fell.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import imageio.v2 as imageio
import torch

from dribblelab.arguments import require_writable_dir
from dribblelab.checkpoints import load_checkpoint
from dribblelab.configs import WalkCheckConfig
from dribblelab.console import EVAL_LOG_NAME, append_log, captured_stdout
from dribblelab.device import resolve_device
from dribblelab.errors import DribbleError
from dribblelab.eval.frames import chase_rgb
from dribblelab.files import atomic_output, atomic_write_text
from dribblelab.policy.build import actor_from_checkpoint
from dribblelab.sim import resolve_backend
from dribblelab.sim.env import build_env
from dribblelab.tasks.dribble.env_cfg import make_walk_env_cfg

SETTLE_S = 2.0
"""Seconds allowed to get going before errors count."""
DIRECTIONS_DEG = (-20.0, -10.0, 0.0, 10.0, 20.0)
"""Commanded directions per speed from straight ahead: within the trained command
box at 0.6 m/s (0.6 sin 20 deg = 0.2 m/s sideways, the box allows 0.25)."""


@dataclass
class WalkCheck:
  speed_mps: float
  envs: int
  fall_rate: float
  """Share of envs that fell during the check."""
  velocity_error_mps: float | None
  """Mean |v_cmd - v_base| after SETTLE_S, over envs that stayed up; None when
  every env fell (a robot that fell tracked nothing, it did not track perfectly)."""
  achieved_speed_mps: float | None
  """Mean planar base speed after SETTLE_S, over envs that stayed up; None when
  every env fell."""

  def summary(self) -> str:
    def mps(value: float | None) -> str:
      return "n/a (all fell)" if value is None else f"{value:.2f} m/s"

    return (
      f"{self.speed_mps:.2f} m/s: falls {100 * self.fall_rate:.0f}%, error "
      f"{mps(self.velocity_error_mps)}, achieved {mps(self.achieved_speed_mps)}"
    )


def _walk_env(
  num_envs: int,
  seconds: float,
  device: str,
  sim: str,
  video: bool,
  log: Path,
  verbose: bool,
):
  """The walking env for the check; its manager tables go to ``log`` unless
  ``verbose``."""
  cfg = make_walk_env_cfg(play=True, video=video)
  command_cfg = cfg.commands["walk"]
  command_cfg.resampling_time_range = (1.0e9, 1.0e9)
  command_cfg.rel_standing_envs = 0.0
  command_cfg.init_velocity_prob = 0.0
  cfg.episode_length_s = seconds + 1.0
  with captured_stdout(verbose) as tables:
    env = build_env(cfg, num_envs, device, sim, seed=0, manual_reset=True)
  append_log(log, tables.getvalue())
  return env


def _command(env, speed: torch.Tensor, angle: torch.Tensor) -> dict:
  """Reset ``env`` and hold, per env, ``speed`` in the direction ``angle`` from
  straight ahead in the heading frame; returns the first observation."""
  env.reset()
  term = env.command_manager.get_term("walk")
  term.vel_command_b[:, 0] = speed * torch.cos(angle)
  term.vel_command_b[:, 1] = speed * torch.sin(angle)
  term.vel_command_b[:, 2] = 0.0
  term.is_world_env[:] = False
  term.is_standing_env[:] = False
  term.compute(dt=0.0)
  return env.observation_manager.compute()


def _rollout(env, actor, obs, seconds: float, video: bool):
  """Run the actor; returns (fell [B], mean error [B], mean speed [B], frames)."""
  term = env.command_manager.get_term("walk")
  steps = round(seconds / env.step_dt)
  settle = round(SETTLE_S / env.step_dt)
  fell = torch.zeros(env.num_envs, dtype=torch.bool, device=env.device)
  error_sum = torch.zeros(env.num_envs, device=env.device)
  speed_sum = torch.zeros(env.num_envs, device=env.device)
  frames = []
  for t in range(steps):
    with torch.no_grad():
      action = actor.action_mean(obs["actor"], actor.encode(obs["privileged"]))
    obs, _, terminated, _, _ = env.step(action)
    fell |= terminated
    if terminated.any():
      # Without auto-reset mjlab refuses to step a finished env; a fallen env is
      # reset to keep the batch stepping, and stays counted as fallen.
      env.reset(env_ids=terminated.nonzero().flatten())
    if t >= settle:
      vel = env.scene["robot"].data.root_link_lin_vel_b[:, :2]
      error_sum += torch.norm(term.command[:, :2] - vel, dim=-1) * ~fell
      speed_sum += torch.norm(vel, dim=-1) * ~fell
    if video:
      frames.append(chase_rgb(env)[0][..., :3])
  counted = max(steps - settle, 1)
  return fell, error_sum / counted, speed_sum / counted, frames


def check_walker(cfg: WalkCheckConfig) -> Path:
  """Write ``walk_check.json`` (and ``walk.mp4``, one env walking at the fastest
  speed: rendering every env would cost far more than the check) into
  ``cfg.out`` (default: beside the checkpoint); the env's manager tables go to
  ``out/env.log`` unless ``cfg.verbose``."""
  checkpoint, speeds, seconds = cfg.checkpoint, cfg.speeds, cfg.seconds
  video, verbose = cfg.video, cfg.verbose
  out = cfg.out or checkpoint.parent / "walk_check"
  if cfg.out is None:  # a default the argument check could not see
    require_writable_dir(out, "--out (default)")
  if seconds <= SETTLE_S:
    raise DribbleError(f"--seconds must exceed the {SETTLE_S} s settling time.")
  if not speeds or min(speeds) < 0:
    raise DribbleError("--speeds must be one or more non-negative speeds in m/s.")
  data = load_checkpoint(checkpoint)
  device = resolve_device(cfg.device)
  sim = resolve_backend(cfg.sim, device)
  directions = len(DIRECTIONS_DEG)
  log = out / EVAL_LOG_NAME
  env = _walk_env(len(speeds) * directions, seconds, device, sim, False, log, verbose)
  try:
    actor = actor_from_checkpoint(data, env, checkpoint)
    angles = torch.deg2rad(torch.tensor(DIRECTIONS_DEG, device=env.device))
    speed = torch.tensor(speeds, device=env.device).repeat_interleave(directions)
    obs = _command(env, speed, angles.repeat(len(speeds)))
    fell, error, achieved, _ = _rollout(env, actor, obs, seconds, video=False)
  finally:
    env.close()
  results = []
  for i, v in enumerate(speeds):
    rows = slice(i * directions, (i + 1) * directions)
    up = ~fell[rows]
    any_up = bool(up.any())
    results.append(
      WalkCheck(
        speed_mps=v,
        envs=directions,
        fall_rate=float(fell[rows].float().mean()),
        velocity_error_mps=float(error[rows][up].mean()) if any_up else None,
        achieved_speed_mps=float(achieved[rows][up].mean()) if any_up else None,
      )
    )
  out.mkdir(parents=True, exist_ok=True)
  if video:
    env = _walk_env(1, seconds, device, sim, True, log, verbose)
    try:
      actor = actor_from_checkpoint(data, env, checkpoint)
      top = torch.tensor([max(speeds)], device=env.device)
      obs = _command(env, top, torch.zeros(1, device=env.device))
      *_, frames = _rollout(env, actor, obs, seconds, video=True)
      fps = round(1.0 / env.step_dt)
    finally:
      env.close()
    with atomic_output(out / "walk.mp4") as tmp:
      imageio.mimwrite(tmp, frames, fps=fps, macro_block_size=8)
  path = out / "walk_check.json"
  report = {
    "checkpoint": str(checkpoint),
    "seconds": seconds,
    "settle_s": SETTLE_S,
    "sim": sim,
    "results": [asdict(r) for r in results],
  }
  atomic_write_text(path, json.dumps(report, indent=2) + "\n")
  for r in results:
    print(f"[walk] {r.summary()}")
  return path
