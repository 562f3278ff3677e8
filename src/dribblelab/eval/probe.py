"""`dribble probe`: does a policy's actor respond to the obstacle (issue 25)?

The actor drives a condition's scenes deterministically on the simulator's state;
on every step where the obstacle is within 1.2 m of the robot, the probes of
:mod:`dribblelab.policy.probe` edit the privileged inputs (obstacle moved 0.3 m,
obstacle absent, ball moved 0.3 m) and measure how far the action mean moves.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from tensordict import TensorDict

from dribblelab.configs import ProbeConfig
from dribblelab.console import captured_stdout
from dribblelab.device import resolve_device
from dribblelab.errors import DribbleError, require_positive
from dribblelab.eval.policies import describe_policy
from dribblelab.eval.rollout import build_eval_env
from dribblelab.files import atomic_write_text
from dribblelab.policy.actor import PRIVILEGED_GROUP, PROPRIO_GROUP
from dribblelab.policy.build import actor_from_checkpoint
from dribblelab.policy.probe import NEAR_M, PROBES, action_response, obstacle_near
from dribblelab.sim import resolve_backend


def _rollout_observations(env, actor, steps: int) -> TensorDict:
  """The actor's observations [steps x envs] while it drives ``env`` for ``steps``
  steps; a fallen or finished env restarts on a new scene."""
  obs, _ = env.reset()
  seen = []
  for _ in range(steps):
    batch = TensorDict(
      {k: obs[k] for k in (PROPRIO_GROUP, PRIVILEGED_GROUP)},
      batch_size=[env.num_envs],
    )
    seen.append(batch.clone())
    with torch.no_grad():
      action = actor(batch)
    obs, _, terminated, truncated, _ = env.step(action)
    ended = (terminated | truncated).nonzero().flatten()
    if len(ended):
      # Without auto-reset mjlab refuses to step a finished env.
      env.reset(env_ids=ended)
  return torch.cat(seen)


def probe_policy(cfg: ProbeConfig) -> dict[str, float | int | str | None]:
  """The three responses of issue 25's table for the actor of a checkpoint (a
  privileged one, or a deployable one's frozen actor), with how many near-obstacle
  samples they read."""
  require_positive(num_envs=cfg.num_envs, steps=cfg.steps)
  num_envs, steps, condition, policy = (
    cfg.num_envs,
    cfg.steps,
    cfg.condition,
    cfg.policy,
  )
  device = resolve_device(cfg.device)
  sim = resolve_backend(cfg.sim, device)
  data, description = describe_policy(cfg.checkpoint, policy)
  if data is None:
    raise DribbleError(
      f"--policy {policy} has no actor to probe: pass a checkpoint or a shipped policy."
    )
  with captured_stdout(cfg.verbose):
    env = build_eval_env(condition, num_envs, device, vision=False, sim=sim)
  try:
    actor = actor_from_checkpoint(data, env, Path(description["checkpoint"]))
    observations = _rollout_observations(env, actor, steps)
  finally:
    env.close()
  near = int(obstacle_near(observations[PRIVILEGED_GROUP], NEAR_M).sum())
  with torch.no_grad():
    actions = actor(observations)
  result: dict[str, float | int | str | None] = {
    "checkpoint": description["checkpoint"],
    "condition": condition,
    "num_envs": num_envs,
    "steps": steps,
    "near_samples": near,
    "action_norm": float(torch.norm(actions, dim=-1).mean()),
  }
  for name, edit in PROBES.items():
    generator = torch.Generator().manual_seed(cfg.seed)
    result[name] = action_response(actor, observations, edit, generator)
  return result


def write_probe(result: dict, out: Path | None) -> Path | None:
  if out is None:
    return None
  atomic_write_text(out, json.dumps(result, indent=2) + "\n")
  return out
