"""Shipping a policy with the package: inference weights only, a manifest entry
that says what it is, a sha256 checked before every load, clear refusals."""

from __future__ import annotations

import json
from pathlib import Path
from typing import get_args

import pytest
import torch

from dribblelab import shipped
from dribblelab.checkpoints import META_KEY
from dribblelab.configs import PolicyKind
from dribblelab.errors import DribbleError, MissingInputError
from dribblelab.eval.policies import describe_policy


def _checkpoint(path: Path, deployable: bool) -> Path:
  """A checkpoint laid out as our runners write them, with training-only parts."""
  data = {
    "actor_state_dict": {"mlp.0.weight": torch.ones(2, 3)},
    "critic_state_dict": {"mlp.0.weight": torch.zeros(2, 3)},
    "optimizer_state_dict": {"state": {}, "param_groups": []},
    "iter": 120,
    "infos": {
      META_KEY: {
        # As the runners write it: phase 1 names its stage, phase 2 its phase.
        **({"phase": 2} if deployable else {"stage": 3}),
        "iteration": 120,
        "sim": "mujoco",
        "samples": 737_280,
        "train_seconds": 5400.0,
      }
    },
  }
  if deployable:
    data["visual_state_dict"] = {"cnn.weight": torch.full((4,), 0.5)}
  torch.save(data, path)
  return path


def test_shipping_keeps_inference_weights_and_records_the_run(tmp_path: Path) -> None:
  ckpt = _checkpoint(tmp_path / "final.pt", deployable=True)
  models = tmp_path / "models"
  entry = shipped.ship(ckpt, "shipped-deployable", "dribble distill ...", models)
  saved = torch.load(models / entry.file, weights_only=True)
  assert set(saved) == {"actor_state_dict", "visual_state_dict", "iter", "infos"}
  assert torch.equal(saved["visual_state_dict"]["cnn.weight"], torch.full((4,), 0.5))
  row = json.loads((models / shipped.MANIFEST_NAME).read_text())[0]
  assert row["kind"] == "deployable" and row["stage"] == "phase2"
  assert (row["iterations"], row["samples"], row["train_hours"]) == (120, 737_280, 1.5)
  assert row["sim"] == "mujoco" and row["command"] == "dribble distill ..."
  assert shipped.shipped_checkpoint("shipped-deployable", models) == models / entry.file


def test_a_changed_shipped_file_is_refused(tmp_path: Path) -> None:
  models = tmp_path / "models"
  ckpt = _checkpoint(tmp_path / "final.pt", deployable=False)
  entry = shipped.ship(ckpt, "shipped-privileged", "dribble curriculum ...", models)
  with (models / entry.file).open("ab") as f:
    f.write(b"\0")
  with pytest.raises(DribbleError, match="sha256"):
    shipped.shipped_checkpoint("shipped-privileged", models)


def test_shipping_refuses_the_wrong_kind_and_an_overwrite(tmp_path: Path) -> None:
  models = tmp_path / "models"
  privileged = _checkpoint(tmp_path / "stage3.pt", deployable=False)
  with pytest.raises(DribbleError, match="shipped-privileged"):
    shipped.ship(privileged, "shipped-deployable", "cmd", models)
  shipped.ship(privileged, "shipped-privileged", "first", models)
  with pytest.raises(DribbleError, match="--overwrite"):
    shipped.ship(privileged, "shipped-privileged", "second", models)
  assert shipped.read_manifest(models)["shipped-privileged"].command == "first"
  shipped.ship(privileged, "shipped-privileged", "second", models, overwrite=True)
  assert shipped.read_manifest(models)["shipped-privileged"].command == "second"


def test_eval_resolves_a_shipped_name(tmp_path: Path, monkeypatch) -> None:
  models = tmp_path / "models"
  monkeypatch.setattr(shipped, "SHIPPED_DIR", models)
  with pytest.raises(MissingInputError, match="no 'shipped-deployable' policy"):
    describe_policy(None, "shipped-deployable")
  shipped.ship(_checkpoint(tmp_path / "d.pt", True), "shipped-deployable", "c")
  data, description = describe_policy(None, "shipped-deployable")
  assert description["policy"] == "deployable"
  assert description["checkpoint"] == str(models / "shipped-deployable.pt")
  assert "critic_state_dict" not in data
  with pytest.raises(DribbleError, match="takes no CHECKPOINT"):
    describe_policy(tmp_path / "d.pt", "shipped-deployable")


def test_every_shipped_name_is_a_policy_choice() -> None:
  assert set(shipped.SHIPPED_NAMES) <= set(get_args(PolicyKind))
  assert set(shipped.KIND_OF_NAME) == set(shipped.SHIPPED_NAMES)


def test_a_broken_manifest_names_the_file(tmp_path: Path) -> None:
  (tmp_path / shipped.MANIFEST_NAME).write_text("{not json")
  with pytest.raises(DribbleError, match="manifest.json"):
    shipped.read_manifest(tmp_path)


def test_shipping_with_onnx_writes_the_export_beside_the_weights(
  distilled_run, tmp_path: Path
) -> None:
  from dribblelab.checkpoints import file_sha256
  from dribblelab.deploy.export import export_shipped

  models = tmp_path / "models"
  stage3 = distilled_run / "stage3" / "final.pt"
  entry = shipped.ship(
    stage3, "shipped-privileged", "cmd", models, export_onnx=export_shipped
  )
  assert entry.onnx == "shipped-privileged.onnx"
  assert entry.onnx_sha256 == file_sha256(models / entry.onnx)
  sidecar = json.loads((models / "shipped-privileged.json").read_text())
  assert sidecar["policy"] == "privileged"
  # The sidecar names its weights by file and digest, not by a path of this machine.
  assert sidecar["source_checkpoint"] == entry.file
  assert sidecar["source_sha256"] == entry.sha256
  assert sorted(p.name for p in models.iterdir()) == [
    "manifest.json",
    "shipped-privileged.json",
    "shipped-privileged.onnx",
    "shipped-privileged.pt",
  ]
  # Shipped again without an export, the old one (of other weights) goes.
  entry = shipped.ship(stage3, "shipped-privileged", "cmd", models, overwrite=True)
  assert entry.onnx == "" and not (models / "shipped-privileged.onnx").exists()
