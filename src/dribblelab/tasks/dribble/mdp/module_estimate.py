"""The privileged observation as a frozen phase-2 module estimates it from depth.

The robust fine-tune with the module in the loop (``dribble train --stage robust
--module-in-loop PHASE2_CKPT``) trains the actor on this in place of the truth:
at every step the module reads the head camera's depth frame and the head's joint
angles, its estimate (:func:`~dribblelab.policy.visual.privileged_estimate`)
becomes the actor's privileged inputs, and the head is aimed from its ball
estimate, exactly as the deployable policy with latent source ``encoder`` acts
on depth alone (``--out-of-view none``). The critic keeps the truth. Where the
perturbed inputs of :mod:`privileged_errors` model the module's errors, these are
its errors, with their dependence on what the camera sees.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import torch
from mjlab.envs import mdp as envs_mdp

from dribblelab.checkpoints import DribbleError

# Modules, not names: dribblelab.policy imports mjlab, whose import loads these
# tasks, so either may be half-initialised here; their names are read at call time.
from dribblelab.policy import build, visual
from dribblelab.sim import mujoco_c
from dribblelab.tasks.dribble.mdp import observations

if TYPE_CHECKING:
  from mjlab.envs.manager_based_rl_env import ManagerBasedRlEnv
  from mjlab.managers.observation_manager import ObservationTermCfg

  from dribblelab.policy.visual import VisualAdaptationModule

HEAD_ACTION = "head"
"""The head's action term, aimed from the module's ball estimate."""


def load_module(path: Path, device: str) -> tuple[VisualAdaptationModule, dict]:
  """The frozen visual module of phase-2 checkpoint ``path`` and the checkpoint."""
  data = build.read_phase2_checkpoint(path, "--module-in-loop")
  module = build.load_visual(data, path, device).requires_grad_(False)
  return module.eval(), data


class module_estimate:
  """Observation term: the privileged group [B, 11] as the frozen module of
  ``params['checkpoint']`` estimates it from depth, at the task's depth settings
  (``params``: ``sensor_name``, ``near``, ``far``, ``head_joints``).

  The module's recurrent state is kept per env and zeroed when an episode resets,
  and it advances once per env step. mjlab also calls the term when it builds the
  manager, at a reset and when the runner asks for the observations: those calls
  return this step's estimate again, except for the envs reset since it was
  computed, which read their new episode's first frame. The checkpoint's own
  latent source is not read: the actor's encoder maps the estimate, as latent
  source ``encoder`` does."""

  def __init__(self, cfg: ObservationTermCfg, env: ManagerBasedRlEnv) -> None:
    checkpoint = cfg.params.get("checkpoint")
    if checkpoint is None:
      raise DribbleError(
        "this task's actor reads a phase-2 module's estimate: give the module's "
        "checkpoint (dribble train --stage robust --module-in-loop PATH)."
      )
    head = env.action_manager.get_term(HEAD_ACTION)
    if head.cfg.mode != "estimate":
      raise DribbleError(
        "a module in the loop aims the head itself: build the env with the head "
        f"in 'estimate' mode, not '{head.cfg.mode}'."
      )
    self.head = head
    self.module, data = load_module(Path(checkpoint), str(env.device))
    # In fp32, as evaluation and the exported ONNX compute it: the actor trains on
    # the estimates a robot gives it (bf16 noise can flip a thresholded presence).
    self.module_step = self.module.step
    if getattr(env.sim, "backend", "warp") == "mujoco":
      # MuJoCo C keeps torch at one thread while its pool steps the physics; the
      # module runs while the physics waits, on every core, as phase 2 acts.
      self.module_step = mujoco_c.on_all_cores(self.module.step)
    head.set_aim_pitch_offset(build.head_aim_offset_of(data))
    n = env.num_envs
    self.hidden = self.module.initial_hidden(n, env.device)
    self.estimate = torch.zeros(n, 11, device=env.device)
    self.ball_pos = torch.zeros(n, 3, device=env.device)
    self.visible = torch.zeros(n, dtype=torch.bool, device=env.device)
    self.fresh = torch.zeros(n, dtype=torch.bool, device=env.device)
    """Envs reset since their estimate was last computed."""
    self.computed_at: int | None = None
    """The env step whose frames ``estimate`` was computed from."""

  def reset(self, env_ids: torch.Tensor | slice | None = None) -> None:
    ids = slice(None) if env_ids is None else env_ids
    self.hidden[ids] = 0.0
    self.fresh[ids] = True

  @torch.no_grad()
  def __call__(
    self,
    env: ManagerBasedRlEnv,
    checkpoint: str | None,
    sensor_name: str,
    near: float,
    far: float,
    head_joints,
  ) -> torch.Tensor:
    del checkpoint  # read once in __init__
    step = int(env.common_step_counter)
    if self.computed_at != step:
      ids: torch.Tensor | slice = slice(None)
    elif self.fresh.any():
      # A reset outside a step (evaluation's, the first): only the reset envs
      # read their new episode's first frame; the others keep this step's.
      ids = self.fresh.nonzero()[:, 0]
    else:
      return self.estimate
    depth = observations.depth_image(env, sensor_name, near, far)[ids]
    head_angles = envs_mdp.joint_pos_rel(env, asset_cfg=head_joints)[ids]
    self._advance(ids, depth, head_angles)
    self.fresh[ids] = False
    self.computed_at = step
    return self.estimate

  def _advance(
    self, ids: torch.Tensor | slice, depth: torch.Tensor, head_angles: torch.Tensor
  ) -> None:
    """One module step of envs ``ids`` on their frames."""
    out = self.module_step(depth, head_angles, self.hidden[ids])
    self.hidden[ids] = out.hidden.float()
    self.estimate[ids] = visual.privileged_estimate(out).float()
    ball_pos, visible = visual.head_estimate(out)
    self.ball_pos[ids] = ball_pos.float()
    self.visible[ids] = visible
    # As the deployable policy: the head aims at the module's ball estimate where
    # it sees the ball and searches where it does not, from the next step on.
    # Copies: the head keeps what it is given, and its reset writes into it.
    self.head.set_ball_estimate(self.ball_pos.clone(), self.visible.clone())
