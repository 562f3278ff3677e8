"""Phase 2: train the visual adaptation module to reproduce the privileged latent.

The stage-3 actor and its privileged encoder are loaded and frozen. Rollouts run
the actor on the student's latent (on-policy for the student, as RMA does), with
the teacher's latent mixed in early: each episode acts on z_priv throughout with
probability ``teacher_mix`` (annealed linearly to 0 over ``teacher_mix_iterations``),
drawn when the episode starts, so the latent an episode acts on never switches
source. The head is aimed as in deployment, from the student's own ball estimate
(a search sweep while it does not see the ball), whichever latent the actor acts
on. The scenes mix no obstacle, a static blocker and an attacker
(:data:`~dribblelab.tasks.dribble.stages.DEPTH_SCENE`). The module learns by
truncated backpropagation through time over ``seq_len`` frames, from the GRU state
the rollout had at the window's start.

L_adapt = ||z_adapt - z_priv||^2 + sum_k lambda_k ||aux_k - truth_k||^2
          + lambda_present BCE(present) + lambda_visible BCE(ball in view)
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch

from dribblelab.configs import DistillConfig
from dribblelab.device import resolve_device
from dribblelab.errors import require_positive
from dribblelab.sim import resolve_backend
from dribblelab.spec import BALL_POS, BALL_VEL
from dribblelab.train.checkpoints import (
  DribbleError,
  atomic_save,
  checkpoint_meta,
  final_checkpoint,
  load_checkpoint,
  resume_point,
)
from dribblelab.train.models import actor_from_checkpoint, load_visual
from dribblelab.train.phase1 import resolve_preset

PHASE2_DIR = "phase2"


@dataclass(frozen=True)
class DistillPreset:
  num_envs: int
  iterations: int
  num_steps_per_env: int
  seq_len: int
  save_interval: int


DISTILL_PRESETS = {
  "smoke": DistillPreset(
    num_envs=4, iterations=3, num_steps_per_env=16, seq_len=8, save_interval=1
  ),
  # 1024 envs x 32 frames of 108x192 float32 = 2.7 GB of depth per rollout.
  "paper": DistillPreset(
    num_envs=1024, iterations=2000, num_steps_per_env=32, seq_len=32, save_interval=100
  ),
}


def teacher_mix_at(cfg: DistillConfig, iteration: int) -> float:
  if cfg.teacher_mix_iterations <= 0:
    return 0.0
  return max(0.0, cfg.teacher_mix * (1.0 - iteration / cfg.teacher_mix_iterations))


def distill(cfg: DistillConfig) -> Path:
  """Train phase 2 to its budget; returns RUN/phase2/final.pt."""
  from tensordict import TensorDict

  from dribblelab.policy.visual import VisualAdaptationModule
  from dribblelab.tasks.dribble.stages import DEPTH_TASK_ID
  from dribblelab.train.phase1 import build_vec_env

  require_positive(
    num_envs=cfg.num_envs,
    iterations=cfg.iterations,
    num_steps_per_env=cfg.num_steps_per_env,
    seq_len=cfg.seq_len,
    save_interval=cfg.save_interval,
    learning_rate=cfg.learning_rate,
  )
  if cfg.run_dir is None and cfg.checkpoint is None:
    raise DribbleError("give --run-dir RUN (phase 1's run) or --checkpoint STAGE3.pt.")
  device = resolve_device(cfg.device)
  sim = resolve_backend(cfg.sim, device)
  preset_name = resolve_preset(cfg.preset, device)
  if preset_name not in DISTILL_PRESETS:
    raise DribbleError(
      f"phase 2 has no --preset {preset_name}: choose "
      f"{' or '.join(DISTILL_PRESETS)} (and --num-envs, --iterations to scale it)."
    )
  preset = DISTILL_PRESETS[preset_name]
  num_envs = cfg.num_envs or preset.num_envs
  iterations = cfg.iterations or preset.iterations
  steps = cfg.num_steps_per_env or preset.num_steps_per_env
  seq_len = cfg.seq_len or min(preset.seq_len, steps)
  save_interval = cfg.save_interval or preset.save_interval
  if steps % seq_len:
    raise DribbleError(f"--seq-len {seq_len} must divide --num-steps-per-env {steps}.")
  source = cfg.checkpoint or final_checkpoint(cfg.run_dir, 3)  # type: ignore[arg-type]
  out_dir = (cfg.run_dir or source.parent.parent) / PHASE2_DIR
  teacher_data = load_checkpoint(source, "stage-3 checkpoint")
  if "visual_state_dict" in teacher_data:
    raise DribbleError(
      f"'{source}' is already a distilled policy; pass the stage-3 checkpoint."
    )
  resume_from = resume_point(out_dir, cfg.resume, cfg.overwrite, "phase 2")
  resume_data = None
  if resume_from is not None:
    resume_data = load_checkpoint(resume_from, "phase-2 checkpoint")
    if "visual_state_dict" not in resume_data:
      raise DribbleError(
        f"'{resume_from}' is not a phase-2 checkpoint; use --overwrite."
      )

  torch.manual_seed(cfg.seed)
  vec = build_vec_env(DEPTH_TASK_ID, num_envs, device, cfg.seed, sim=sim)
  env = vec.unwrapped
  try:
    actor = actor_from_checkpoint(teacher_data, env, source)
    for parameter in actor.parameters():
      parameter.requires_grad_(False)
    visual = VisualAdaptationModule().to(device)
    optimizer = torch.optim.Adam(visual.parameters(), lr=cfg.learning_rate)
    start = 0
    if resume_data is not None:
      visual = load_visual(resume_data, resume_from, device)
      optimizer = torch.optim.Adam(visual.parameters(), lr=cfg.learning_rate)
      optimizer.load_state_dict(resume_data["optimizer_state_dict"])
      start = int(resume_data["iter"]) + 1
    if cfg.overwrite and out_dir.exists():
      shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    config = {k: str(v) if isinstance(v, Path) else v for k, v in asdict(cfg).items()}
    config.update(
      num_envs=num_envs,
      iterations=iterations,
      num_steps_per_env=steps,
      seq_len=seq_len,
      source=str(source),
      device=device,
      sim=sim,
    )
    (out_dir / "distill_config.json").write_text(json.dumps(config, indent=2) + "\n")

    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(log_dir=str(out_dir), flush_secs=10)
    trainer = _Trainer(cfg, env, actor, visual, optimizer, steps, seq_len)
    obs, _ = env.reset()
    obs = TensorDict(obs, batch_size=[env.num_envs])
    clock = time.time()
    for it in range(start, iterations):
      began = time.time()
      logs, obs = trainer.iteration(obs, teacher_mix_at(cfg, it))
      # Training time per iteration, so curves count hours without the pauses
      # between sessions (rsl_rl logs its own for phase 1).
      logs["iteration_s"] = time.time() - began
      for key, value in logs.items():
        writer.add_scalar(f"Distill/{key}", value, it)
      done_its = it - start + 1
      eta = (time.time() - clock) / done_its * (iterations - it - 1)
      rate = steps * env.num_envs * done_its / (time.time() - clock)
      print(
        f"[distill] it {it + 1}/{iterations}  latent {logs['latent']:.4f}  "
        f"ball_pos_err {logs['ball_pos_error_m']:.3f} m  {rate:.0f} steps/s  ETA {eta:.0f} s",
        flush=True,
      )
      meta = {
        "phase": 2,
        "sim": sim,
        "iteration": it,
        "max_iterations": iterations,
        "config": config,
      }
      if it % save_interval == 0:
        _save(
          out_dir / f"model_{it}.pt", visual, optimizer, teacher_data, it, meta, False
        )
    writer.close()
    final = out_dir / "final.pt"
    _save(
      final,
      visual,
      optimizer,
      teacher_data,
      iterations - 1,
      {"phase": 2, "sim": sim, "config": config},
      True,
    )
    return final
  finally:
    env.close()


def _save(
  path: Path, visual, optimizer, teacher_data, it: int, meta: dict, finished: bool
) -> None:
  atomic_save(
    {
      "visual_state_dict": visual.state_dict(),
      "optimizer_state_dict": optimizer.state_dict(),
      "actor_state_dict": teacher_data["actor_state_dict"],
      "iter": it,
      "infos": {
        "dribblelab": {
          **meta,
          "finished": finished,
          "stage3": checkpoint_meta(teacher_data),
        }
      },
    },
    path,
  )


class _Trainer:
  """One iteration: an on-policy rollout, then TBPTT updates over its windows."""

  def __init__(
    self, cfg: DistillConfig, env, actor, visual, optimizer, steps: int, seq_len: int
  ):
    self.cfg, self.env, self.actor, self.visual = cfg, env, actor, visual
    self.optimizer, self.steps, self.seq_len = optimizer, steps, seq_len
    self.head = env.action_manager.get_term("head")
    self.hidden = visual.initial_hidden(env.num_envs, env.device)
    self.episode_start = torch.ones(env.num_envs, dtype=torch.bool, device=env.device)
    self.use_teacher = torch.zeros(env.num_envs, 1, dtype=torch.bool, device=env.device)

  @torch.no_grad()
  def rollout(self, obs, mix: float):
    from dribblelab.policy.visual import head_estimate
    from dribblelab.tasks.dribble.env_cfg import HEAD_GROUP, VISIBILITY_GROUP

    frames: dict[str, list[torch.Tensor]] = {
      k: [] for k in ("depth", "head", "privileged", "visible", "starts")
    }
    window_starts = []
    for t in range(self.steps):
      if t % self.seq_len == 0:
        # TBPTT restarts each window from the state the rollout had there.
        window_starts.append(self.hidden.clone())
      self.hidden = self.hidden * (~self.episode_start).float().unsqueeze(-1)
      # Each episode draws its latent's source once, when it starts.
      draw = torch.rand(self.env.num_envs, 1, device=self.env.device) < mix
      start = self.episode_start.unsqueeze(-1)
      self.use_teacher = torch.where(start, draw, self.use_teacher)
      out = self.visual.step(obs["depth"], obs[HEAD_GROUP], self.hidden)
      self.hidden = out.hidden
      self.head.set_ball_estimate(*head_estimate(out))
      z_priv = self.actor.encode(obs["privileged"])
      z = torch.where(self.use_teacher, z_priv, out.z)
      frames["depth"].append(obs["depth"])
      frames["head"].append(obs[HEAD_GROUP])
      frames["privileged"].append(obs["privileged"])
      frames["visible"].append(obs[VISIBILITY_GROUP])
      frames["starts"].append(self.episode_start.clone())
      action = self.actor.action_mean(obs["actor"], z)
      next_obs, _, terminated, timed_out, _ = self.env.step(action)
      self.episode_start = terminated | timed_out
      obs = type(obs)(next_obs, batch_size=obs.batch_size)
    return obs, window_starts, {k: torch.stack(v) for k, v in frames.items()}

  def losses(
    self, out, privileged: torch.Tensor, visible: torch.Tensor
  ) -> dict[str, torch.Tensor]:
    from torch.nn.functional import binary_cross_entropy_with_logits as bce

    from dribblelab.policy.visual import split_privileged

    with torch.no_grad():
      z_priv = self.actor.encode(privileged)
    truth = split_privileged(privileged)
    present = truth["present"]

    def sq(name: str) -> torch.Tensor:
      return torch.sum((out.aux[name] - truth[name]) ** 2, dim=-1)

    def masked(values: torch.Tensor) -> torch.Tensor:
      return (values * present).sum() / present.sum().clamp(min=1.0)

    return {
      "latent": torch.sum((out.z - z_priv) ** 2, dim=-1).mean(),
      "ball_pos": sq("ball_pos").mean(),
      "ball_vel": sq("ball_vel").mean(),
      "obs_pos": masked(sq("obstacle_pos")),
      "obs_vel": masked(sq("obstacle_vel")),
      "obs_present": bce(out.obstacle_present[..., 0], present),
      "ball_visible": bce(out.ball_visible, visible),
    }

  def total(self, terms: dict[str, torch.Tensor]) -> torch.Tensor:
    c = self.cfg
    return (
      terms["latent"]
      + c.lambda_ball_pos * terms["ball_pos"]
      + c.lambda_ball_vel * terms["ball_vel"]
      + c.lambda_obs_pos * terms["obs_pos"]
      + c.lambda_obs_vel * terms["obs_vel"]
      + c.lambda_obs_present * terms["obs_present"]
      + c.lambda_ball_visible * terms["ball_visible"]
    )

  def iteration(self, obs, mix: float) -> tuple[dict[str, float], Any]:
    obs, window_starts, frames = self.rollout(obs, mix)
    sums: dict[str, float] = {}
    errors = {"ball_pos_error_m": 0.0, "ball_vel_error_mps": 0.0}
    windows = self.steps // self.seq_len
    for w in range(windows):
      window = slice(w * self.seq_len, (w + 1) * self.seq_len)
      out = self.visual.sequence(
        frames["depth"][window],
        frames["head"][window],
        window_starts[w],
        frames["starts"][window],
      )
      privileged = frames["privileged"][window]
      terms = self.losses(out, privileged, frames["visible"][window])
      loss = self.total(terms)
      self.optimizer.zero_grad()
      loss.backward()
      torch.nn.utils.clip_grad_norm_(self.visual.parameters(), 1.0)
      self.optimizer.step()
      for key, value in {**terms, "total": loss}.items():
        sums[key] = sums.get(key, 0.0) + value.item() / windows
      with torch.no_grad():
        ball_pos_error = (out.aux["ball_pos"] - privileged[..., BALL_POS]).norm(dim=-1)
        ball_vel_error = (out.aux["ball_vel"] - privileged[..., BALL_VEL]).norm(dim=-1)
      errors["ball_pos_error_m"] += ball_pos_error.mean().item() / windows
      errors["ball_vel_error_mps"] += ball_vel_error.mean().item() / windows
    teacher_share = self.use_teacher.float().mean().item()
    return {**sums, **errors, "teacher_mix": mix, "teacher_share": teacher_share}, obs


def __getattr__(name: str):
  """The deployable evaluation adapter moved to :mod:`dribblelab.eval.policies`;
  the old names still resolve here."""
  if name in ("DeployableEvalPolicy", "deployable_eval_policy"):
    from dribblelab.eval import policies

    return getattr(policies, name)
  raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
