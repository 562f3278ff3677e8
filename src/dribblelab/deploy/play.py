"""`dribble play`: watch a policy in mjlab's viewer (viser in a headless setting,
the native MuJoCo viewer where a display exists)."""

from __future__ import annotations

import ipaddress
import os
import socket

import torch
from mjlab.rl import RslRlVecEnvWrapper
from mjlab.viewer import NativeMujocoViewer, ViserPlayViewer

from dribblelab.configs import DEFAULT_HOST, DEFAULT_PORT, EvalConfig, PlayConfig
from dribblelab.device import resolve_device
from dribblelab.errors import DribbleError
from dribblelab.eval.policies import describe_policy, load_policy
from dribblelab.eval.protocol import validate
from dribblelab.sim.env import build_env
from dribblelab.tasks.dribble.env_cfg import make_dribble_env_cfg
from dribblelab.tasks.dribble.mdp import metrics
from dribblelab.tasks.dribble.stages import CONDITIONS


class ViewerPolicy:
  """Adapts an evaluation policy to the viewer's ``policy(obs) -> actions``; it
  resets a recurrent policy's state wherever an episode has just begun."""

  def __init__(self, policy, env) -> None:
    self.policy = policy
    self.env = env

  def __call__(self, obs) -> torch.Tensor:
    started = (self.env.episode_length_buf == 0).nonzero().flatten()
    if len(started):
      self.policy.reset(started)
    return self.policy.act(obs, metrics.ball_in_view(self.env) > 0)


def resolve_viewer(viewer: str) -> str:
  if viewer != "auto":
    return viewer
  has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
  return "native" if has_display else "viser"


def is_loopback(host: str) -> bool:
  if host == "localhost":
    return True
  try:
    return ipaddress.ip_address(host).is_loopback
  except ValueError:
    return False


def check_listen_address(host: str, port: int) -> None:
  """Refuse a host this machine cannot listen on before anything is built: viser
  would retry a thousand ports and then wait forever."""
  if not 0 <= port <= 65535:
    raise DribbleError(f"--port {port} is not a TCP port: choose one in 0-65535.")
  try:
    family, kind, proto, _, address = socket.getaddrinfo(
      host, 0, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE
    )[0]
    with socket.socket(family, kind, proto) as probe:
      probe.bind(address)
  except OSError as exc:
    raise DribbleError(
      f"--host {host} is not an address this machine can listen on "
      f"({exc.strerror or type(exc).__name__}): keep the default {DEFAULT_HOST} "
      "and reach it through an SSH tunnel."
    ) from exc


def viewer_url(host: str, port: int) -> str:
  if host in ("0.0.0.0", "::"):
    host = "localhost"  # a wildcard is not an address a browser can open
  elif ":" in host:
    host = f"[{host}]"
  return f"http://{host}:{port}"


def start_viser_server(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT):
  """Start viser's web server on ``host``:``port`` and print the URL to open."""
  import viser

  check_listen_address(host, port)
  server = viser.ViserServer(host=host, port=port, label="dribblelab")
  # viser moves on to the next free port when this one is taken.
  bound = server.get_port()
  print(f"[dribble] viewer: open {viewer_url(host, bound)}")
  if is_loopback(host):
    print(
      "[dribble] it listens on this machine only; from another one, tunnel it: "
      f"ssh -L {bound}:127.0.0.1:{bound} user@this-machine, then open "
      f"http://127.0.0.1:{bound} there."
    )
  else:
    print(
      f"[dribble] warning: it listens on {host}, so anyone who can reach port "
      f"{bound} can watch and drive it (no authentication)."
    )
  return server


def play(cfg: PlayConfig) -> None:
  """Open the viewer on ``cfg.condition``; it runs until closed (or
  ``cfg.num_steps``)."""
  validate(EvalConfig(conditions=(cfg.condition,), num_envs=cfg.num_envs))
  kind = resolve_viewer(cfg.viewer)
  host, port, num_steps = cfg.host, cfg.port, cfg.num_steps
  if kind == "viser":
    check_listen_address(host, port)
  data, description = describe_policy(cfg.checkpoint, cfg.policy)

  env_cfg = make_dribble_env_cfg(
    CONDITIONS[cfg.condition], vision=description["policy"] == "deployable", play=True
  )
  env = build_env(env_cfg, cfg.num_envs, resolve_device(cfg.device), cfg.sim)
  vec = RslRlVecEnvWrapper(env)
  policy = ViewerPolicy(load_policy(data, description, env, "none"), env)
  try:
    if kind == "native":
      NativeMujocoViewer(vec, policy).run(num_steps=num_steps)
    else:
      server = start_viser_server(host, port)
      try:
        ViserPlayViewer(vec, policy, viser_server=server).run(num_steps=num_steps)
      finally:
        server.stop()
  finally:
    env.close()
