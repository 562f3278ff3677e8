"""Phase 2 on several processes: torch.distributed's own collectives, as rsl_rl's
PPO uses them for phase 1, around this project's update rule.

Each process (``torchrun --nproc-per-node N``, or mjlab-style launchers that set
``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK``) runs its own envs and rollout; the
visual module starts from rank 0's weights, and every optimizer step uses the
gradient averaged over the processes, so every process holds the same module
throughout. Rank 0 alone writes logs and checkpoints. NCCL on CUDA, gloo on the
CPU (where it is tested).
"""

from __future__ import annotations

import os

import torch
import torch.distributed as dist


def world_size() -> int:
  return int(os.environ.get("WORLD_SIZE", "1"))


def active() -> bool:
  return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def rank() -> int:
  return dist.get_rank() if active() else 0


def is_main() -> bool:
  return rank() == 0


def init(device: str) -> str:
  """Join the process group the launcher describes (no-op for one process);
  returns the device this process trains on (``cuda:LOCAL_RANK`` on CUDA)."""
  if world_size() <= 1 or active():
    return device
  backend = "nccl" if device.startswith("cuda") else "gloo"
  dist.init_process_group(backend=backend)
  if device.startswith("cuda"):
    device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
    torch.cuda.set_device(device)
  return device


def broadcast_module(module: torch.nn.Module) -> None:
  """Every process takes rank 0's parameters and buffers."""
  if not active():
    return
  with torch.no_grad():
    for tensor in [*module.parameters(), *module.buffers()]:
      dist.broadcast(tensor.data, src=0)


def average_gradients(module: torch.nn.Module) -> None:
  """Replace each gradient by its mean over the processes (one collective)."""
  if not active():
    return
  grads = [p.grad for p in module.parameters() if p.grad is not None]
  if not grads:
    return
  flat = torch.cat([g.reshape(-1) for g in grads])
  dist.all_reduce(flat, op=dist.ReduceOp.SUM)
  flat /= dist.get_world_size()
  offset = 0
  for g in grads:
    g.copy_(flat[offset : offset + g.numel()].view_as(g))
    offset += g.numel()
