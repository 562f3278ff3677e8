"""Which torch device a command runs on: a neutral helper every layer may use."""

from __future__ import annotations

import torch

from dribblelab.errors import DribbleError


def resolve_device(device: str) -> str:
  """``auto`` picks the first CUDA device if any, else the CPU; a CUDA device that
  is not there is a :class:`DribbleError`."""
  if device == "auto":
    return "cuda:0" if torch.cuda.is_available() else "cpu"
  if device.startswith("cuda") and not torch.cuda.is_available():
    raise DribbleError(
      f"--device {device} asked for CUDA, but none is available: use --device cpu."
    )
  return device
