"""Simulation backends under mjlab's managers: MuJoCo Warp (mjlab's own) and MuJoCo C
(mjbatch) for CPUs. Light to import: the heavy modules load when an env is built."""

from __future__ import annotations

from typing import Literal

from dribblelab.errors import DribbleError

SimBackend = Literal["auto", "warp", "mujoco"]
BACKENDS: tuple[str, ...] = ("auto", "warp", "mujoco")


def resolve_backend(name: str, device: str) -> str:
  """``auto`` is Warp on CUDA and MuJoCo C on the CPU; refuse what cannot run."""
  if name not in BACKENDS:
    raise DribbleError(
      f"unknown simulation backend '{name}': choose one of {', '.join(BACKENDS)}."
    )
  on_cuda = str(device).startswith("cuda")
  if name == "auto":
    return "warp" if on_cuda else "mujoco"
  if name == "mujoco" and on_cuda:
    raise DribbleError(
      f"--sim mujoco runs on the CPU, but --device is {device}: use --device cpu or "
      "--sim warp."
    )
  return name
