"""MP4s of single trials: the chase camera with the head depth image inset.

A trial is rolled out by the evaluation's own routine
(:func:`dribblelab.eval.rollout.run_trials`), so the video shows the scene, the
noise and the policy that `dribble eval` gives that trial. Rendered by MuJoCo
Warp's own renderer, which runs on the CPU too: no GPU, display or OpenGL needed.
"""

from __future__ import annotations

from pathlib import Path

from dribblelab.configs import EvalConfig, VideoConfig
from dribblelab.device import resolve_device
from dribblelab.errors import DribbleError
from dribblelab.eval.frames import TrialVideoRecorder
from dribblelab.eval.policies import describe_policy, load_policy
from dribblelab.eval.protocol import validate
from dribblelab.eval.rollout import build_eval_env, run_trials


def render_trial(cfg: VideoConfig) -> Path:
  """One evaluation trial, rendered for at most ``cfg.seconds`` (or until it
  ends)."""
  condition, seed, trial, seconds = cfg.condition, cfg.seed, cfg.trial, cfg.seconds
  validate(EvalConfig(conditions=(condition,)))
  if seconds <= 0:
    raise DribbleError(f"--seconds must be positive, got {seconds}.")
  data, description = describe_policy(cfg.checkpoint, cfg.policy)
  device = resolve_device(cfg.device)
  env = build_eval_env(condition, 1, device, vision=True, video=True, sim=cfg.sim)
  try:
    policy = load_policy(data, description, env, "none")
    recorder = TrialVideoRecorder(cfg.out, condition, [(seed, trial)], env)
    # At least one frame, so that even the shortest request leaves a video.
    max_steps = max(1, round(seconds * recorder.fps))
    run_trials(env, policy, condition, [(seed, trial)], [recorder], max_steps=max_steps)
    recorder.close_unfinished()  # a trial still running after ``seconds``
    (path,) = recorder.written
    return path
  finally:
    env.close()
