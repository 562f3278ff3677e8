"""`dribble walk-check`: its report, its quiet console, its refusals."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from dribblelab.configs import WalkCheckConfig
from dribblelab.errors import DribbleError
from dribblelab.eval import walk
from dribblelab.eval.walk import DIRECTIONS_DEG, check_walker

pytestmark = pytest.mark.slow


def _home_pose_policy(checkpoint: Path, out: Path) -> Path:
  """``checkpoint`` with its actor's output layer zeroed: every action is 0, the
  joint targets are the home pose."""
  data = torch.load(checkpoint, weights_only=True)
  for name in ("mlp.6.weight", "mlp.6.bias"):
    data["actor_state_dict"][name].zero_()
  torch.save(data, out)
  return out


def test_a_check_reports_each_speed_quietly(smoke_run, tmp_path, capsys, monkeypatch):
  # A stage-0 checkpoint has the walker's actor layout, so the check runs on it.
  # The home pose is not passively stable: the T1 holding it sinks within about a
  # second, so the check here is short and starts counting early.
  monkeypatch.setattr(walk, "SETTLE_S", 0.1)
  policy = _home_pose_policy(smoke_run / "stage0" / "final.pt", tmp_path / "home.pt")
  out = tmp_path / "check"
  path = check_walker(
    WalkCheckConfig(
      checkpoint=policy,
      speeds=(0.0, 0.3),
      seconds=0.6,
      out=out,
      device="cpu",
      sim="mujoco",
      video=False,
    )
  )
  report = json.loads(path.read_text())
  assert [r["speed_mps"] for r in report["results"]] == [0.0, 0.3]
  for result in report["results"]:
    assert result["envs"] == len(DIRECTIONS_DEG)
    assert result["fall_rate"] == 0.0
    # Means over the same steps of |v_cmd - v| and |v|: the triangle inequality
    # bounds one by the other and the commanded speed.
    error, achieved = result["velocity_error_mps"], result["achieved_speed_mps"]
    assert result["speed_mps"] - achieved - 1e-4 <= error
    assert error <= result["speed_mps"] + achieved + 1e-4
  standing = report["results"][0]
  assert standing["velocity_error_mps"] == pytest.approx(
    standing["achieved_speed_mps"], abs=1e-4
  )
  printed = capsys.readouterr().out
  assert "EventManager" not in printed
  assert len(printed.splitlines()) <= 4
  assert "EventManager" in (out / "env.log").read_text()
  assert not (out / "walk.mp4").exists()


def test_a_robot_that_always_falls_has_no_tracking_error(smoke_run, tmp_path):
  # Two smoke iterations leave a policy that falls within the settling time.
  path = check_walker(
    WalkCheckConfig(
      checkpoint=smoke_run / "stage0" / "final.pt",
      speeds=(0.3,),
      seconds=2.5,
      out=tmp_path / "check",
      device="cpu",
      sim="mujoco",
      video=False,
    )
  )
  (result,) = json.loads(path.read_text())["results"]
  assert result["fall_rate"] == 1.0
  assert result["velocity_error_mps"] is None
  assert result["achieved_speed_mps"] is None


@pytest.mark.parametrize(
  "kwargs, message",
  [
    ({"seconds": 1.0}, "must exceed"),
    ({"speeds": (-0.3,)}, "non-negative"),
  ],
)
def test_bad_checks_are_refused_before_anything_is_written(
  smoke_run, tmp_path, kwargs, message
):
  args = dict(speeds=(0.3,), seconds=3.0, device="cpu", sim="mujoco", video=False)
  args.update(kwargs)
  with pytest.raises(DribbleError, match=message):
    check_walker(
      WalkCheckConfig(
        checkpoint=smoke_run / "stage0" / "final.pt", out=tmp_path / "check", **args
      )
    )
  assert not (tmp_path / "check").exists()
