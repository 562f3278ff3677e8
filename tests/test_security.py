"""Opening a file never runs its code, and the viewer stays on this machine unless
told otherwise. No env is built: every refusal comes before one would be."""

from __future__ import annotations

import hashlib
import os
import pickle
import socket
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
import tyro

from dribblelab.checkpoints import (
  META_KEY,
  atomic_save,
  load_checkpoint,
  verify_sha256,
)
from dribblelab.cli import main
from dribblelab.deploy import play as play_module
from dribblelab.deploy.cli_configs import PlayConfig
from dribblelab.errors import DribbleError, MissingInputError

MARKER = "PWNED"


class _Exploit:
  """Unpickling this runs a shell command: what a crafted checkpoint would do."""

  def __init__(self, marker: Path) -> None:
    self.marker = marker

  def __reduce__(self):
    return (os.system, (f"touch {self.marker}",))


def _policy_dict(payload: object) -> dict:
  """Our keys, so that only the exploit hidden in ``infos`` is wrong."""
  return {"actor_state_dict": {"w": torch.zeros(2)}, "iter": 0, "infos": payload}


def _write_torch(obj: object, path: Path) -> None:
  torch.save(obj, path)


def _write_pickle(obj: object, path: Path, protocol: int = 2) -> None:
  # Not torch's zip format: torch.load falls back to its legacy reader.
  with path.open("wb") as f:
    pickle.dump(obj, f, protocol=protocol)


def _crafted(path: Path, marker: Path, how: str) -> Path:
  path.parent.mkdir(parents=True, exist_ok=True)
  exploit = _Exploit(marker)
  if how == "bare":
    _write_torch(exploit, path)
  elif how == "in_infos":
    _write_torch(_policy_dict(exploit), path)
  else:
    _write_pickle(_policy_dict(exploit), path, int(how[-1]))
  return path


def _tree(root: Path) -> set[Path]:
  return set(root.rglob("*"))


def _refused(argv: list[str], capsys) -> str:
  """Run the CLI; assert it ended in the one-line error, and return that line."""
  capsys.readouterr()
  assert main(argv) == 2
  err = capsys.readouterr().err.strip()
  assert err.startswith("dribble: error: "), err
  assert "\n" not in err and "Traceback" not in err, err
  return err


# (files to plant under tmp_path, argv); {run}, {file}, {out} are filled in.
COMMANDS: dict[str, tuple[tuple[str, ...], list[str]]] = {
  "eval": (("evil.pt",), ["eval", "{file}", "--out", "{out}"]),
  "export": (("evil.pt",), ["export", "--run-dir", "{file}", "--out", "{out}"]),
  "export_run": (
    ("run/phase2/final.pt",),
    ["export", "--run-dir", "{run}", "--out", "{out}"],
  ),
  "video": (("evil.pt",), ["video", "{file}", "--out", "{out}"]),
  "play": (("evil.pt",), ["play", "{file}", "--viewer", "viser", "--port", "0"]),
  "distill": (
    ("evil.pt",),
    ["distill", "--checkpoint", "{file}", "--run-dir", "{run}"],
  ),
  "train_init_teacher": (
    ("evil.pt",),
    ["train", "--stage", "1", "--run-dir", "{run}", "--init", "{file}"]
    + ["--teacher", "{file}"],
  ),
  "train_resume": (
    ("run/stage0/model_3.pt",),
    ["train", "--stage", "0", "--run-dir", "{run}", "--from-scratch", "--resume"],
  ),
  "curriculum": (
    ("run/stage0/final.pt",),
    ["curriculum", "--run-dir", "{run}", "--from-scratch", "--preset", "smoke"],
  ),
  "ablate": (
    ("run/stage1/final.pt", "run/stage2/final.pt", "run/stage3/final.pt"),
    ["ablate", "--run-dir", "{run}"],
  ),
}


def _argv(template: list[str], tmp_path: Path) -> list[str]:
  names = {
    "file": tmp_path / "evil.pt",
    "run": tmp_path / "run",
    "out": tmp_path / "out",
  }
  return [arg.format(**{k: str(v) for k, v in names.items()}) for arg in template]


def test_the_crafted_file_is_armed(tmp_path):
  """Guards the tests below: unpickled the unsafe way, the file does run code."""
  marker = tmp_path / MARKER
  evil = _crafted(tmp_path / "evil.pt", marker, "in_infos")
  torch.load(evil, weights_only=False)
  assert marker.exists()


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_refuses_a_crafted_checkpoint(tmp_path, capsys, command):
  planted, template = COMMANDS[command]
  marker = tmp_path / MARKER
  for name in planted:
    _crafted(tmp_path / name, marker, "in_infos")
  before = _tree(tmp_path)
  err = _refused(_argv(template, tmp_path), capsys)
  assert "could run as code" in err and "posix.system" in err
  assert not marker.exists()
  assert _tree(tmp_path) == before  # nothing written, --out included


@pytest.mark.parametrize(
  "how", ["bare", "in_infos", "pickle_protocol2", "pickle_protocol4"]
)
def test_eval_refuses_every_shape_of_crafted_file(tmp_path, capsys, how):
  marker = tmp_path / MARKER
  _crafted(tmp_path / "evil.pt", marker, how)
  _refused(_argv(COMMANDS["eval"][1], tmp_path), capsys)
  assert not marker.exists()
  assert not (tmp_path / "out").exists()


FOREIGN: dict[str, tuple[Callable[[Path], None], str]] = {
  "plain_dict": (
    lambda p: _write_torch({"weights": torch.zeros(3)}, p),
    "no 'actor_state_dict'",
  ),
  "tensor": (lambda p: _write_torch(torch.zeros(3), p), "a Tensor"),
  "list": (lambda p: _write_torch([1, 2, 3], p), "a list"),
  "plain_pickle": (lambda p: _write_pickle({"a": 1}, p), "not a readable"),
  "actor_not_tensors": (
    lambda p: _write_torch({"actor_state_dict": {"w": "text"}}, p),
    "malformed 'actor_state_dict'",
  ),
  "infos_not_dict": (lambda p: _write_torch(_policy_dict([1]), p), "malformed 'infos'"),
  "not_a_pickle": (lambda p: p.write_bytes(b"hello"), "not a readable"),
}


@pytest.mark.parametrize("kind", sorted(FOREIGN))
def test_a_file_that_is_not_ours_is_refused(tmp_path, kind):
  write, message = FOREIGN[kind]
  path = tmp_path / "foreign.pt"
  write(path)
  with pytest.raises(DribbleError, match=message):
    load_checkpoint(path)


@pytest.mark.parametrize("kind", ["plain_dict", "tensor", "list"])
def test_eval_gives_a_foreign_file_the_clean_error(tmp_path, capsys, kind):
  FOREIGN[kind][0](tmp_path / "evil.pt")
  err = _refused(_argv(COMMANDS["eval"][1], tmp_path), capsys)
  assert "not a dribblelab or rsl_rl checkpoint" in err
  assert not (tmp_path / "out").exists()


def _trained_parts() -> tuple[torch.nn.Module, torch.optim.Optimizer]:
  net = torch.nn.Sequential(
    torch.nn.Linear(4, 8), torch.nn.ELU(), torch.nn.Linear(8, 2)
  )
  optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
  net(torch.ones(3, 4)).sum().backward()
  optimizer.step()  # gives the optimizer state its tensors and step counters
  return net, optimizer


def test_our_own_checkpoints_still_load(tmp_path):
  """The layout DribbleRunner.save and phase 2's _save write."""
  actor, optimizer = _trained_parts()
  critic, _ = _trained_parts()
  meta = {
    "stage": 1,
    "task_id": "Dribble-T1-Stage1",
    "sim": "mujoco",
    "iteration": 7,
    "finished": False,
    "config": {"run_dir": "runs/x", "init": None, "learning_rate": 1e-3, "seed": 42},
  }
  phase1 = {
    "actor_state_dict": actor.state_dict(),
    "critic_state_dict": critic.state_dict(),
    "optimizer_state_dict": optimizer.state_dict(),
    "iter": 7,
    "infos": {"env_state": {"common_step_counter": 168}, META_KEY: meta},
  }
  atomic_save(phase1, tmp_path / "model_7.pt")
  data = load_checkpoint(tmp_path / "model_7.pt")
  assert data["infos"] == phase1["infos"]
  assert data["iter"] == 7
  for key, tensor in phase1["actor_state_dict"].items():
    assert torch.equal(data["actor_state_dict"][key], tensor)
  torch.optim.Adam(actor.parameters()).load_state_dict(data["optimizer_state_dict"])

  visual, _ = _trained_parts()
  phase2 = {
    "visual_state_dict": visual.state_dict(),
    "optimizer_state_dict": optimizer.state_dict(),
    "actor_state_dict": actor.state_dict(),
    "iter": 2,
    "infos": {META_KEY: {"phase": 2, "finished": True, "stage3": meta}},
  }
  atomic_save(phase2, tmp_path / "final.pt")
  assert load_checkpoint(tmp_path / "final.pt")["infos"] == phase2["infos"]


def test_verify_sha256(tmp_path):
  path = tmp_path / "model.onnx"
  path.write_bytes(b"weights")
  digest = hashlib.sha256(b"weights").hexdigest()
  verify_sha256(path, digest)
  verify_sha256(path, f" {digest.upper()}\n")  # as pasted from a manifest
  with pytest.raises(DribbleError, match=f"has sha256 {digest}, but 0{63 * 'f'}"):
    verify_sha256(path, "0" + 63 * "f")
  with pytest.raises(DribbleError, match="not 64 hex digits"):
    verify_sha256(path, "abc")
  with pytest.raises(MissingInputError, match="does not exist"):
    verify_sha256(tmp_path / "absent.onnx", digest)


def test_the_viewer_defaults_to_loopback_and_takes_host_and_port(monkeypatch):
  assert PlayConfig().host == "127.0.0.1"
  parsed = tyro.cli(PlayConfig, args=["--host", "0.0.0.0", "--port", "9000"])
  assert (parsed.host, parsed.port) == ("0.0.0.0", 9000)

  seen = {}
  monkeypatch.setattr(
    play_module, "play", lambda cfg: seen.update(host=cfg.host, port=cfg.port)
  )
  assert main(["play", "--policy", "zero", "--host", "::1", "--port", "9001"]) == 0
  assert (seen["host"], seen["port"]) == ("::1", 9001)
  assert main(["play", "--policy", "zero"]) == 0
  assert seen["host"] == "127.0.0.1"


def test_viewer_urls_and_loopback():
  assert play_module.viewer_url("127.0.0.1", 8080) == "http://127.0.0.1:8080"
  assert play_module.viewer_url("::1", 8080) == "http://[::1]:8080"
  assert play_module.viewer_url("0.0.0.0", 8080) == "http://localhost:8080"
  assert play_module.is_loopback("localhost") and play_module.is_loopback("::1")
  assert not play_module.is_loopback("0.0.0.0")
  assert not play_module.is_loopback("192.168.1.4")


@pytest.mark.parametrize(
  "host, port, message",
  [
    ("no-such-host.invalid", 8080, "not an address this machine can listen on"),
    ("203.0.113.7", 8080, "not an address this machine can listen on"),
    ("127.0.0.1", 70000, "not a TCP port"),
  ],
)
def test_a_host_we_cannot_listen_on_is_refused(host, port, message):
  with pytest.raises(DribbleError, match=message):
    play_module.check_listen_address(host, port)


def _listening_hosts(port: int) -> set[str]:
  """Local addresses (kernel hex) of the sockets listening on ``port``."""
  hosts = set()
  for table in ("/proc/net/tcp", "/proc/net/tcp6"):
    if not os.path.exists(table):
      continue
    with open(table) as f:
      for line in f.readlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        address, hex_port = local.split(":")
        if state == "0A" and int(hex_port, 16) == port:  # 0A: LISTEN
          hosts.add(address)
  return hosts


@pytest.mark.skipif(not os.path.exists("/proc/net/tcp"), reason="needs Linux /proc")
def test_a_started_viewer_listens_on_loopback_only(capsys):
  server = play_module.start_viser_server(port=0)
  try:
    port = server.get_port()
    assert server.get_host() == "127.0.0.1"
    assert _listening_hosts(port) == {"0100007F"}  # 127.0.0.1, and nothing else
    socket.create_connection(("127.0.0.1", port), timeout=5).close()
  finally:
    server.stop()
  out = capsys.readouterr().out
  assert f"open http://127.0.0.1:{port}" in out
  assert f"ssh -L {port}:127.0.0.1:{port}" in out
