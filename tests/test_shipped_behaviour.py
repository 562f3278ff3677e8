"""The shipped policies behave as trained ones: on a few no-obstacle trials of the
protocol (MuJoCo C, deterministic actions) they stay upright and bring the ball to
the target. An untrained policy does neither: on these four scenes the zero and
the random policy fell in every trial, within two seconds (measured once with the
same EvalConfig and --policy zero / random; not asserted here, as it costs a
minute of CI for a fact about untrained policies).

A policy not shipped yet is skipped with the reason; once the manifest lists it,
this test runs on the shipped file. Not a timed test."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import build_env

from dribblelab.configs import EvalConfig
from dribblelab.eval.protocol import evaluate
from dribblelab.eval.records import read_records
from dribblelab.shipped import SHIPPED_NAMES, read_manifest

pytestmark = pytest.mark.slow

TRIALS = 4
"""Trials of seed 0 of the no-obstacle condition: the protocol's own scenes."""
MIN_SUCCESSES = 3
"""Of ``TRIALS``; a policy with the 80% success rate of our goal passes about four
times in five, and the scenes are fixed, so a given policy passes or fails always."""


@pytest.mark.parametrize("name", SHIPPED_NAMES)
def test_shipped_policy_keeps_its_feet_and_scores(name: str, tmp_path: Path) -> None:
  if name not in read_manifest():
    pytest.skip(f"{name} is not shipped yet (dribblelab/models/manifest.json)")
  out = evaluate(
    EvalConfig(
      policy=name,
      conditions=("no_obstacle",),
      seeds=1,
      trials=TRIALS,
      num_envs=TRIALS,
      device="cpu",
      sim="mujoco",
      out=tmp_path / "eval",
      trajectories=0,
    )
  )
  outcomes = [r["outcome"] for r in read_records(out / "trials.jsonl")]
  assert len(outcomes) == TRIALS
  assert outcomes.count("fall") == 0, outcomes
  assert outcomes.count("success") >= MIN_SUCCESSES, outcomes
  # The records are pinned to the shipped file, so that an evaluation resumed
  # after the policy is re-shipped cannot pool the two versions' trials.
  protocol = json.loads((out / "protocol.json").read_text())
  assert protocol["checkpoint_sha256"] == read_manifest()[name].sha256


@pytest.mark.parametrize("name", SHIPPED_NAMES)
def test_shipped_onnx_computes_what_the_shipped_weights_do(name: str) -> None:
  """The ONNX file shipped beside a policy is the export of those weights: its
  digest is the manifest's and onnxruntime gives the checkpoint's actions."""
  import numpy as np
  import onnxruntime as ort
  import torch

  from dribblelab.checkpoints import load_checkpoint, verify_sha256
  from dribblelab.policy.build import (
    actor_from_checkpoint,
    latent_source_of,
    load_visual,
  )
  from dribblelab.policy.deployable import DeployablePolicy
  from dribblelab.shipped import SHIPPED_DIR, shipped_checkpoint

  entry = read_manifest().get(name)
  if entry is None or not entry.onnx:
    pytest.skip(f"{name} has no shipped ONNX export (dribblelab/models/manifest.json)")
  verify_sha256(SHIPPED_DIR / entry.onnx, entry.onnx_sha256)
  path = shipped_checkpoint(name)
  data = load_checkpoint(path)
  vision = entry.kind == "deployable"
  # The actor's input sizes come from an env; it needs no camera.
  env = build_env("Dribble-T1-Eval-Static", 1, sim="mujoco")
  try:
    actor = actor_from_checkpoint(data, env, path).cpu()
  finally:
    env.close()
  session = ort.InferenceSession(
    str(SHIPPED_DIR / entry.onnx), providers=["CPUExecutionProvider"]
  )
  torch.manual_seed(0)
  proprio = torch.randn(1, 73)
  with torch.no_grad():
    if vision:
      # The latent source the checkpoint names: the export holds that graph.
      source = latent_source_of(data, path)
      policy = DeployablePolicy(load_visual(data, path, "cpu"), actor, source)
      feed = {
        "proprio": proprio,
        "head_joint_pos": torch.zeros(1, 2),
        "depth": torch.rand(1, 1, 108, 192),
        "hidden": torch.zeros(1, 256),
      }
      expected = policy(*feed.values())[0]
    else:
      feed = {"proprio": proprio, "privileged": torch.randn(1, 11)}
      expected = actor.action_mean(proprio, actor.encode(feed["privileged"]))
  got = session.run(None, {k: v.numpy() for k, v in feed.items()})[0]
  np.testing.assert_allclose(got, expected.numpy(), atol=1e-4)
