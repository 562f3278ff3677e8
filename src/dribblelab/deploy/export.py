"""ONNX export of the deployable policy (and of a phase-1 stage policy), with the
sidecar a robot-side runner needs."""

from __future__ import annotations

import json
import math
import tempfile
import warnings
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn
from mjlab.utils.lab_api.math import quat_apply_inverse

from dribblelab.checkpoints import (
  DribbleError,
  file_sha256,
  final_checkpoint,
  infer_kind,
  load_checkpoint,
)
from dribblelab.configs import ExportConfig, ShipConfig
from dribblelab.console import captured_stdout
from dribblelab.eval.rollout import build_eval_env
from dribblelab.files import atomic_output, atomic_write_text
from dribblelab.policy.build import (
  actor_from_checkpoint,
  head_aim_offset_of,
  latent_source_of,
  load_visual,
)
from dribblelab.policy.deployable import DeployablePolicy
from dribblelab.robots import t1
from dribblelab.shipped import ShippedModel, ship
from dribblelab.tasks.dribble import env_cfg, stages
from dribblelab.tasks.dribble.mdp import geometry

OPSET = 18
DEPLOYABLE_INPUTS = ("proprio", "head_joint_pos", "depth", "hidden")
DEPLOYABLE_OUTPUTS = (
  "action",
  "hidden_out",
  "ball_pos",
  "ball_vel",
  "obstacle_pos",
  "obstacle_vel",
  "ball_visible",
  "obstacle_present",
)
PRIVILEGED_INPUTS = ("proprio", "privileged")


class _PrivilegedExport(nn.Module):
  """[proprio, privileged] -> action, for sim-to-sim work with ground truth."""

  def __init__(self, actor: nn.Module) -> None:
    super().__init__()
    self.actor = actor

  def forward(self, proprio: torch.Tensor, privileged: torch.Tensor) -> torch.Tensor:
    told = self.actor.told_proprio(proprio, privileged)
    return self.actor.action_mean(told, self.actor.encode(privileged))


def onnx_export(
  module: nn.Module, inputs: tuple, path: Path, names_in, names_out
) -> None:
  module.eval()
  path.parent.mkdir(parents=True, exist_ok=True)
  with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    # The legacy (TorchScript) exporter, as mjlab uses: no dynamo graph breaks.
    with atomic_output(path) as tmp:
      torch.onnx.export(
        module,
        inputs,
        str(tmp),
        input_names=list(names_in),
        output_names=list(names_out),
        opset_version=OPSET,
        dynamo=False,
      )


def head_controller(env, kind: str) -> dict[str, Any]:
  """How the robot aims its head: from the policy's own ball estimate (deployable)
  or at the ball's true position (privileged, sim-to-sim only)."""
  head = env.action_manager.get_term("head")
  cfg = head.cfg
  data = env.scene["robot"].data
  pivot_body = env.scene["robot"].find_bodies(("H1",))[0][0]
  pivot_b = quat_apply_inverse(
    data.root_link_quat_w[:1],
    data.body_link_pos_w[:1, pivot_body] - data.root_link_pos_w[:1],
  )[0]
  head_ids = head._joint_ids.tolist()
  soft = data.soft_joint_pos_limits[0, head_ids].tolist()  # [2, 2]
  common = {
    # The head's targets stay in these (the joints' soft limits, which the
    # simulator's head controller clamped to; the hard ranges are wider).
    "joint_limits_rad": {"yaw": soft[0], "pitch": soft[1]},
    "rate_limit_rad_s": cfg.max_rate,
    "reset_pose_rad": {"yaw": 0.0, "pitch": cfg.fixed_pitch},
    "pitch_sign": "positive pitch turns the camera down",
  }
  if kind != "deployable":
    return {"aim": "the ball's true position (simulation only)", **common}
  return {
    "aim": (
      "while ball_visible > 0.5: yaw = atan2(y, x), pitch = atan2(-z, hypot(x, y)) "
      "- aim_pitch_offset_rad, of ball_pos - pivot_in_trunk_m (trunk frame)"
    ),
    "aim_pitch_offset_rad": head.aim_pitch_offset,
    "pivot_in_trunk_m": [round(float(v), 4) for v in pivot_b],
    "search": {
      "when": "ball_visible <= 0.5, and at the start of every episode",
      "yaw_rad": "amplitude * sin(2 pi t / period), t advancing only while searching",
      "amplitude_rad": cfg.search_yaw_amplitude,
      "period_s": cfg.search_period_s,
      "pitch_rad": cfg.search_pitch,
    },
    **common,
  }


def sidecar(env, kind: str) -> dict[str, Any]:
  """Everything a robot-side runner needs besides the network."""
  robot = env.scene["robot"]
  model = env.sim.mj_model
  gains = {}
  for name in t1.ALL_JOINTS:
    act = model.actuator(f"robot/{name}")
    gains[name] = {
      "kp": float(act.gainprm[0]),
      "kd": float(-act.biasprm[2]),
      "torque_limit": float(act.forcerange[1]),
    }
  default = robot.data.default_joint_pos[0].tolist()
  default_by_name = dict(zip(robot.joint_names, default, strict=True))
  manager = env.observation_manager
  layout, offset = [], 0
  for term, dims in zip(
    manager.active_terms["actor"], manager.group_obs_term_dim["actor"], strict=True
  ):
    size = int(math.prod(dims))
    layout.append({"term": term, "start": offset, "size": size})
    offset += size
  focal = t1.depth_focal_px()
  gait = env.command_manager.get_term("gait")
  return {
    "format": "dribblelab-policy/1",
    "policy": kind,
    "onnx": {
      "inputs": list(DEPLOYABLE_INPUTS if kind == "deployable" else PRIVILEGED_INPUTS),
      "outputs": list(DEPLOYABLE_OUTPUTS if kind == "deployable" else ("action",)),
      "opset": OPSET,
      "hidden_dim": 256,
      "hidden_reset": "zeros at the start of every episode",
    },
    "control": {
      "rate_hz": 1.0 / env.step_dt,
      "physics_dt_s": env.physics_dt,
      "decimation": env.cfg.decimation,
      "action_joints": list(t1.BODY_JOINTS),
      "action_scale_rad": t1.ACTION_SCALE_RAD,
      "action_offset": "default joint position",
      "target": "q_target = default + action_scale * action",
      "head_joints": list(t1.HEAD_JOINTS),
      "head_controller": head_controller(env, kind),
    },
    "joints": {
      "order": list(t1.ALL_JOINTS),
      "default_pos_rad": {name: default_by_name[name] for name in t1.ALL_JOINTS},
      "pd_gains": gains,
      # The robot runtime clamps every target into these (the model's joint
      # ranges; in training the targets were never clamped, the joints stopped
      # at these ranges).
      "limits_rad": {
        name: [float(v) for v in model.joint(f"robot/{name}").range]
        for name in t1.ALL_JOINTS
      },
    },
    "safety": {
      "max_tilt_rad": stages.FALL_TILT_RAD,
      "min_trunk_height_m": stages.FALL_HEIGHT,
      "stale_state_periods": 3,
    },
    "task": {
      "success_radius_m": stages.SUCCESS_RADIUS,
      "ball_speed_command_mps": list(
        stages.CONDITIONS["no_obstacle"].ball_speed_command
      ),
      "command": "ball velocity toward the target at the commanded speed, 0 within "
      "the success radius",
    },
    "observation": {
      "proprio_dim": offset,
      "layout": layout,
      "joint_terms_use": list(t1.BODY_JOINTS),
      "joint_pos": "relative to default_pos_rad",
      "gait_period_s": gait.cfg.period_s,
      "gait_phase": "[sin(2 pi phase), cos(2 pi phase)], phase advancing 1 per period",
      "ball_velocity_command": "m/s, robot heading frame, toward the target",
      "normalization": "inside the network",
      "head_joint_pos": (
        f"[1, 2] float32: {', '.join(t1.HEAD_JOINTS)} encoder angles in rad "
        "(the home pose is 0); deployable policy only"
      ),
    },
    "depth": {
      "height": t1.DEPTH_HEIGHT,
      "width": t1.DEPTH_WIDTH,
      "near_m": env_cfg.DEPTH_NEAR_M,
      "far_m": env_cfg.DEPTH_FAR_M,
      "preprocess": "planar depth in m; invalid (0) -> far; clip [near, far]; divide by far",
      "layout": "[1, 1, H, W] float32, row 0 at the top",
      "intrinsics": {
        "fx": focal,
        "fy": focal,
        "cx": t1.DEPTH_WIDTH / 2,
        "cy": t1.DEPTH_HEIGHT / 2,
        "fovy_deg": t1.DEPTH_FOVY_DEG,
      },
      "mount": {
        "parent_body": t1.HEAD_BODY,
        "pos_m": list(t1.CAMERA_POS_IN_HEAD),
        "pitch_rad": t1.CAMERA_PITCH_IN_HEAD_RAD,
        "camera": geometry.CAMERA_MODEL_NAME,
      },
    },
  }


def export_checkpoint(path: Path, out: Path) -> list[Path]:
  """Export one checkpoint (phase-1 or distilled) into ``out``."""
  data = load_checkpoint(path, "checkpoint")
  kind = infer_kind(data)
  env = build_eval_env("attacker", 1, "cpu", vision=kind == "deployable")
  try:
    actor = actor_from_checkpoint(data, env, path).cpu()
    proprio = torch.zeros(1, actor.proprio_dim)
    if kind == "deployable":
      # The sidecar's head law aims as this policy's own head did.
      env.action_manager.get_term("head").set_aim_pitch_offset(head_aim_offset_of(data))
      module: nn.Module = DeployablePolicy(
        load_visual(data, path, "cpu"), actor, latent_source_of(data, path)
      )
      inputs: tuple = (
        proprio,
        torch.zeros(1, 2),
        torch.zeros(1, 1, 108, 192),
        torch.zeros(1, 256),
      )
      names_in, names_out = DEPLOYABLE_INPUTS, DEPLOYABLE_OUTPUTS
      stem = "deployable"
    else:
      module = _PrivilegedExport(actor)
      inputs = (proprio, torch.zeros(1, actor.privileged_dim))
      names_in, names_out = PRIVILEGED_INPUTS, ("action",)
      stem = "privileged"
    onnx_path = out / f"{stem}.onnx"
    onnx_export(module, inputs, onnx_path, names_in, names_out)
    meta = sidecar(env, kind)
    meta["source_checkpoint"] = str(path)
    json_path = out / f"{stem}.json"
    atomic_write_text(json_path, json.dumps(meta, indent=2) + "\n")
    return [onnx_path, json_path]
  finally:
    env.close()


def export(cfg: ExportConfig) -> list[Path]:
  if cfg.run_dir.is_file():
    return export_checkpoint(cfg.run_dir, cfg.out or cfg.run_dir.parent / "export")
  out = cfg.out or cfg.run_dir / "export"
  deployable = cfg.run_dir / "phase2" / "final.pt"
  stage3 = final_checkpoint(cfg.run_dir, 3)
  if not deployable.is_file() and not stage3.is_file():
    raise DribbleError(
      f"'{cfg.run_dir}' has neither phase2/final.pt nor stage3/final.pt: train it first "
      "(`dribble pipeline --run-dir RUN`) or pass a checkpoint file."
    )
  present = [c for c in (deployable, stage3) if c.is_file()]
  # Refuse a bad stage-3 file before the deployable policy's files are written.
  for checkpoint in present:
    load_checkpoint(checkpoint, "checkpoint")
  paths = []
  for checkpoint in present:
    paths += export_checkpoint(checkpoint, out)
  return paths


def export_shipped(weights: Path, name: str, directory: Path) -> Path:
  """``dribble export`` of shipped ``weights`` into ``directory`` as ``name.onnx``
  and ``name.json`` (``dribble ship`` calls it); returns the ONNX file."""
  with tempfile.TemporaryDirectory(dir=directory) as scratch:
    with captured_stdout(verbose=False):  # the env's manager tables
      onnx_path, sidecar_path = export_checkpoint(weights, Path(scratch))
    # Name the source by file and digest, not by this machine's path to it.
    sidecar = json.loads(sidecar_path.read_text())
    sidecar["source_checkpoint"] = weights.name
    sidecar["source_sha256"] = file_sha256(weights)
    atomic_write_text(sidecar_path, json.dumps(sidecar, indent=2) + "\n")
    onnx_path.replace(directory / f"{name}.onnx")
    sidecar_path.replace(directory / f"{name}.json")
  return directory / f"{name}.onnx"


def ship_checkpoint(cfg: ShipConfig) -> ShippedModel:
  """`dribble ship`: ``cfg.checkpoint``'s inference weights under ``cfg.name``,
  with their ONNX export unless ``cfg.onnx`` is off."""
  return ship(
    cfg.checkpoint,
    cfg.name,
    cfg.command,
    notes=cfg.notes,
    overwrite=cfg.overwrite,
    export_onnx=export_shipped if cfg.onnx else None,
  )
