"""Phase 2 on two processes (issue 27): gloo on the CPU, torch.distributed's own
collectives around the project's update rule."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp
from test_distill import FakeDepthEnv, _rollout_frames
from test_phase1 import make_models

from dribblelab.configs import DistillConfig
from dribblelab.policy.visual import VisualAdaptationModule
from dribblelab.train import data_parallel
from dribblelab.train.distill_algorithm import LatentDistillation


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def _update(rank: int, frames_seed: int) -> VisualAdaptationModule:
  """One update of a visual module whose initial weights depend on ``rank``, on
  frames drawn with ``frames_seed``."""
  obs, actor, _ = make_models()
  actor.requires_grad_(False)
  torch.manual_seed(100 + rank)  # every process starts elsewhere ...
  visual = VisualAdaptationModule()
  data_parallel.broadcast_module(visual)  # ... until rank 0's weights are shared
  env = FakeDepthEnv(obs)
  env.generator.manual_seed(frames_seed)
  frames = _rollout_frames(env, 4)
  optimizer = torch.optim.Adam(visual.parameters(), lr=1e-3)
  alg = LatentDistillation(DistillConfig(), actor.eval(), visual, optimizer, 2)
  torch.manual_seed(0)  # the same group draws everywhere
  alg.update(frames, [visual.initial_hidden(2), visual.initial_hidden(2)])
  return visual


def _worker(rank: int, world: int, port: int, out: str) -> None:
  os.environ.update(
    MASTER_ADDR="127.0.0.1",
    MASTER_PORT=str(port),
    RANK=str(rank),
    LOCAL_RANK=str(rank),
    WORLD_SIZE=str(world),
  )
  torch.set_num_threads(1)
  assert data_parallel.init("cpu") == "cpu" and data_parallel.active()
  visual = _update(rank, frames_seed=rank)
  torch.save(visual.state_dict(), Path(out) / f"rank{rank}.pt")
  torch.distributed.destroy_process_group()


def test_two_processes_hold_one_module_trained_on_both_rollouts(tmp_path):
  mp.spawn(_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
  ranks = [torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1)]
  # The same module in both processes after the step ...
  for key, value in ranks[0].items():
    assert torch.equal(value, ranks[1][key]), key
  # ... and not the one rank 0 would have reached on its own frames: rank 1's
  # rollout entered the averaged gradient.
  alone = _update(0, frames_seed=0).state_dict()
  assert any(not torch.allclose(v, alone[k]) for k, v in ranks[0].items())
  # One process alone is plain training, the collectives no-ops.
  assert not data_parallel.active() and data_parallel.rank() == 0


@pytest.mark.slow
def test_distill_runs_on_two_processes_with_torchrun(smoke_run, tmp_path):
  """`torchrun --nproc-per-node 2 -m dribblelab.cli distill ...` on the CPU: two
  processes of three smoke iterations, one folder written by rank 0."""
  out = tmp_path / "phase2"
  done = subprocess.run(
    [
      str(Path(sys.executable).with_name("torchrun")),
      "--nproc-per-node",
      "2",
      "--master-port",
      str(_free_port()),
      "-m",
      "dribblelab.cli",
      "distill",
      "--checkpoint",
      str(smoke_run / "stage3" / "final.pt"),
      "--out-dir",
      str(out),
      "--preset",
      "smoke",
      "--sim",
      "mujoco",
      "--device",
      "cpu",
    ],
    capture_output=True,
    text=True,
    timeout=900,
  )
  assert done.returncode == 0, done.stderr[-3000:]
  assert json.loads((out / "distill_config.json").read_text())["processes"] == 2
  assert (out / "final.pt").is_file()
  assert len(list(out.glob("events.out.tfevents.*"))) == 1  # rank 0 alone logs
