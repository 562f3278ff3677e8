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
