"""The phase-2 visual adaptation module: depth frames to the policy's latent.

e_t = f_cnn(D_t) in R^64,  h_t = GRU([e_t, q_head_t], h_{t-1}) in R^256,
z_t = f_proj(h_t) in R^64, with auxiliary heads regressing the ball and
nearest-obstacle state (and classifying the obstacle's presence) from z_t, and a
head on h_t that says whether the ball is in the image.

The head joint angles q_head (yaw, pitch: the head's encoders) join the image
embedding because the camera moves with the head: where the ball lies in the
trunk frame, which the latent and its auxiliary targets are expressed in, depends
on where the head points, and the image alone cannot say that.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn as nn
from rsl_rl.modules import EmpiricalNormalization

from dribblelab.robots.t1 import DEPTH_HEIGHT, DEPTH_WIDTH
from dribblelab.spec import (
  BALL_POS,
  CNN_ACTIVATIONS,
  EGO_MOTION,
  EGO_MOTION_DIM,
  LATENT_SOURCES,
  OBSTACLE_PRESENT,
  ORACLE_NONE,
  PRIVILEGED_LAYOUT,
  CnnActivation,
  CnnPrecisionName,
  LatentSource,
  privileged_slice,
)

EMBED_DIM = 64
HEAD_DIM = 2
"""Head joint angles (yaw, pitch) in rad, read beside each frame."""
HIDDEN_DIM = 256
LATENT_DIM = 64
AUX_DIMS = {k: v for k, v in PRIVILEGED_LAYOUT.items() if k != "obstacle_present"}
"""Auxiliary targets, in the privileged observation's order and frames."""
CONV_LAYERS = (
  (1, 16, 5, 2, 2),
  (16, 32, 3, 2, 1),
  (32, 64, 3, 2, 1),
  (64, 64, 3, 2, 1),
)
"""(in channels, out channels, kernel, stride, padding) of each convolution."""

CnnPrecision = Literal["fp32", "bf16"]
FAST_FRAMES_PER_CALL = 64
"""Frames per convolution call on the fast path: at bf16, forward and backward of
1,024 frames took 0.54 ms per frame in calls of 16 or 64 frames against 0.68 in
one call (two cores, docs/benchmarks.md, "Phase 2 at bf16"), smaller feature maps
fitting the caches between a convolution and its ELU (ELUs were 40% of the
one-call time)."""


def bf16_matmul_in_hardware() -> bool:
  """Whether this CPU multiplies bfloat16 in hardware (AMX tiles or AVX512-BF16),
  where oneDNN's bf16 convolutions run about twice as fast as fp32 ones."""
  cpu = getattr(torch, "cpu", None)
  try:
    return bool(cpu._is_amx_tile_supported() or cpu._is_avx512_bf16_supported())
  except AttributeError:  # a torch without these probes: assume not
    return False


def resolve_precision(
  name: CnnPrecisionName, device: str | torch.device, what: str
) -> CnnPrecision:
  """``fp32`` or ``bf16``: what a config's precision ``name`` means on ``device``
  (``auto``: bf16 on a CPU that multiplies bf16 in hardware, fp32 elsewhere and
  on CUDA). ``what`` names the setting in the error."""
  if name == "auto":
    on_cpu = torch.device(device).type == "cpu"
    return "bf16" if on_cpu and bf16_matmul_in_hardware() else "fp32"
  if name in ("fp32", "bf16"):
    return name
  raise ValueError(f"unknown {what} precision '{name}': auto, fp32 or bf16.")


def resolve_cnn_compute(
  name: CnnPrecisionName, device: str | torch.device
) -> tuple[CnnPrecision, int | None]:
  """The precision and frames per call a config's ``cnn_precision`` means on
  ``device`` (:meth:`DepthCNN.set_compute`'s arguments)."""
  if resolve_precision(name, device, "CNN") == "fp32":
    return "fp32", None
  # A GPU keeps its whole batch in one call: its caches are not the limit.
  on_cpu = torch.device(device).type == "cpu"
  return "bf16", FAST_FRAMES_PER_CALL if on_cpu else None


def cnn_nonlinearity(activation: CnnActivation) -> nn.Module:
  """The layer after each convolution and after the CNN's linear layer, in place."""
  if activation == "elu":
    return nn.ELU(inplace=True)
  if activation == "relu":
    return nn.ReLU(inplace=True)
  raise ValueError(
    f"unknown CNN activation '{activation}': {' or '.join(CNN_ACTIVATIONS)}."
  )


class DepthCNN(nn.Module):
  """f_cnn: four strided convolutions (ELU, or ReLU where asked) and a linear layer
  to R^64.

  On a 1 x 108 x 192 frame the feature maps are 16x54x96, 32x27x48, 64x14x24 and
  64x7x12; the flattened 5376 values feed the linear layer. Cost per frame:
  35.36 MFLOPs (multiply-adds counted as 2) and 404,608 parameters, most of them
  (344,128) in the linear layer, which keeps where in the image the ball is.
  """

  def __init__(self, activation: CnnActivation = "elu") -> None:
    super().__init__()
    # In place: no layer's backward needs the output an activation overwrites (a
    # convolution and a linear layer keep their inputs), and ELU's and ReLU's own
    # backward read their output instead of their input. The same values, one
    # feature map less written and read per layer: phase 2's update took 6-19%
    # less time with ELUs in place (issue 28, session 22, docs/benchmarks.md).
    # Neither has weights, so the state dict is the same for both: the activation
    # travels in the checkpoint's config (build.load_visual reads it).
    self.activation: CnnActivation = activation
    layers: list[nn.Module] = []
    for c_in, c_out, kernel, stride, padding in CONV_LAYERS:
      conv = nn.Conv2d(c_in, c_out, kernel, stride, padding)
      layers += [conv, cnn_nonlinearity(activation)]
    self.conv = nn.Sequential(*layers).to(memory_format=torch.channels_last)
    with torch.no_grad():
      flat = self.conv(torch.zeros(1, 1, DEPTH_HEIGHT, DEPTH_WIDTH)).numel()
    self.head = nn.Sequential(
      nn.Flatten(), nn.Linear(flat, EMBED_DIM), cnn_nonlinearity(activation)
    )
    self.precision: CnnPrecision = "fp32"
    """How the layers compute (not saved with the weights, which stay fp32):
    fp32, or bf16 under CPU autocast (fp32 weights, bf16 products)."""
    self.frames_per_call: int | None = None
    """Frames per call of the layers; None: the whole batch in one call."""

  def set_compute(
    self, precision: CnnPrecision, frames_per_call: int | None = None
  ) -> DepthCNN:
    """Choose how :meth:`forward` computes; the weights are untouched."""
    if precision not in ("fp32", "bf16"):
      raise ValueError(f"unknown CNN precision '{precision}': fp32 or bf16.")
    self.precision, self.frames_per_call = precision, frames_per_call
    return self

  def forward(self, depth: torch.Tensor) -> torch.Tensor:
    """[B, 1, 108, 192] -> [B, 64], in fp32 whatever the precision inside."""
    # Channels-last convolutions are faster on a CPU (1.1x forward, 1.3x forward
    # and backward on two cores, `dribble bench --distill-envs`, docs/benchmarks.md);
    # the flattened features, and so the weights, are the same in either layout.
    depth = depth.contiguous(memory_format=torch.channels_last)
    with torch.autocast(
      depth.device.type, dtype=torch.bfloat16, enabled=self.precision == "bf16"
    ):
      if self.frames_per_call is None or depth.shape[0] <= self.frames_per_call:
        embedding = self.head(self.conv(depth))
      else:
        chunks = depth.split(self.frames_per_call)
        embedding = torch.cat([self.head(self.conv(c)) for c in chunks])
    return embedding.float()


def cnn_cost(cnn: DepthCNN) -> tuple[int, int]:
  """(FLOPs, parameters) of one forward pass on one frame, counted from the layers."""
  flops, h, w = 0, DEPTH_HEIGHT, DEPTH_WIDTH
  for c_in, c_out, kernel, stride, padding in CONV_LAYERS:
    h = (h + 2 * padding - kernel) // stride + 1
    w = (w + 2 * padding - kernel) // stride + 1
    flops += 2 * c_in * c_out * kernel * kernel * h * w
  linear = cnn.head[1]
  flops += 2 * linear.in_features * linear.out_features
  return flops, sum(p.numel() for p in cnn.parameters())


@dataclass
class VisualOutput:
  z: torch.Tensor
  """[..., 64] the latent handed to the actor."""
  hidden: torch.Tensor
  """[B, 256] the GRU state after the last frame."""
  aux: dict[str, torch.Tensor]
  """Auxiliary estimates keyed as AUX_DIMS."""
  obstacle_present: torch.Tensor
  """[..., 1] logit that an obstacle is in the scene (the privileged flag)."""
  ball_visible: torch.Tensor
  """[..., 1] logit that the ball is in this frame's view."""


class VisualAdaptationModule(nn.Module):
  """CNN + GRU + projection, with auxiliary ball and obstacle heads.

  With ``ego_motion`` (ours, off in the paper's module) the GRU also reads how the
  robot itself moves, the actor's proprioception without its command
  (``spec.EGO_MOTION``), normalised by running statistics the module keeps: a
  blocker the robot has walked past is out of the camera's view, and without its
  own motion the GRU cannot carry it along (issue 25, docs/training.md)."""

  def __init__(
    self, cnn_activation: CnnActivation = "elu", ego_motion: bool = False
  ) -> None:
    super().__init__()
    self.cnn = DepthCNN(cnn_activation)
    self.ego_motion = ego_motion
    self.ego_normalizer = EmpiricalNormalization(EGO_MOTION_DIM) if ego_motion else None
    gru_inputs = EMBED_DIM + HEAD_DIM + (EGO_MOTION_DIM if ego_motion else 0)
    self.gru = nn.GRUCell(gru_inputs, HIDDEN_DIM)
    self.proj = nn.Sequential(
      nn.Linear(HIDDEN_DIM, 128), nn.ELU(), nn.Linear(128, LATENT_DIM)
    )
    self.aux_heads = nn.ModuleDict(
      {name: nn.Linear(LATENT_DIM, dim) for name, dim in AUX_DIMS.items()}
    )
    self.presence_head = nn.Linear(LATENT_DIM, 1)
    # Visibility is a fact about the image, not the scene the latent summarises,
    # so it is read from the GRU state and leaves the latent free to match z_priv.
    self.visibility_head = nn.Linear(HIDDEN_DIM, 1)

  def initial_hidden(
    self, batch: int, device: torch.device | str = "cpu"
  ) -> torch.Tensor:
    return torch.zeros(batch, HIDDEN_DIM, device=device)

  def learn_ego_motion_statistics(self, proprio: torch.Tensor) -> None:
    """Fold a batch of the actor's proprioception [B, 73] into the running
    statistics the ego-motion input is normalised by (in training mode only, as
    rsl_rl's normaliser; nothing for a module without ego motion)."""
    if self.ego_normalizer is not None:
      self.ego_normalizer.update(proprio[..., EGO_MOTION].reshape(-1, EGO_MOTION_DIM))

  def _gru_inputs(
    self, embedding: torch.Tensor, head: torch.Tensor, proprio: torch.Tensor | None
  ) -> torch.Tensor:
    """[..., 66] (embedding, head angles), plus the normalised ego motion [..., 71]
    where the module reads it from ``proprio`` [..., 73]."""
    if self.ego_normalizer is None:
      return torch.cat([embedding, head], dim=-1)
    if proprio is None:
      raise ValueError(
        "this visual module reads the robot's own motion: pass the actor's "
        "proprioception beside the frames."
      )
    ego = self.ego_normalizer(proprio[..., EGO_MOTION])
    return torch.cat([embedding, head, ego], dim=-1)

  def _outputs(self, states: torch.Tensor, hidden: torch.Tensor) -> VisualOutput:
    """Every head on GRU states [..., 256]; ``hidden`` is the last one [B, 256]."""
    z = self.proj(states)
    return VisualOutput(
      z=z,
      hidden=hidden,
      aux={k: head(z) for k, head in self.aux_heads.items()},
      obstacle_present=self.presence_head(z),
      ball_visible=self.visibility_head(states),
    )

  def step(
    self,
    depth: torch.Tensor,
    head: torch.Tensor,
    hidden: torch.Tensor,
    proprio: torch.Tensor | None = None,
  ) -> VisualOutput:
    """One frame per env: depth [B, 1, H, W], head angles [B, 2], hidden [B, 256]
    and, for a module with ego motion, the actor's proprioception [B, 73]."""
    inputs = self._gru_inputs(self.cnn(depth), head, proprio)
    hidden = self.gru(inputs, hidden)
    return self._outputs(hidden, hidden)

  def sequence(
    self,
    depth: torch.Tensor,
    head: torch.Tensor,
    hidden: torch.Tensor,
    episode_start: torch.Tensor,
    proprio: torch.Tensor | None = None,
  ) -> VisualOutput:
    """Frames [T, B, 1, H, W], head angles [T, B, 2] (and proprioception [T, B,
    73] for a module with ego motion) from state ``hidden``; ``episode_start``
    [T, B] marks frames that begin a new episode, where the GRU state is zeroed
    first."""
    steps, batch = depth.shape[:2]
    embeddings = self.cnn(depth.flatten(0, 1)).view(steps, batch, EMBED_DIM)
    inputs = self._gru_inputs(embeddings, head, proprio)  # [T, B, 66 or 137]
    states = []
    for t in range(steps):
      hidden = hidden * (~episode_start[t]).float().unsqueeze(-1)
      hidden = self.gru(inputs[t], hidden)
      states.append(hidden)
    return self._outputs(torch.stack(states), hidden)


def with_ego_motion(module: VisualAdaptationModule) -> VisualAdaptationModule:
  """``module`` given the ego-motion inputs (issue 25): every weight as it was and
  the GRU's weights on the new inputs zero, so the widened module computes what
  ``module`` does until training moves them, and a trained module can learn to use
  the robot's motion without starting over. The inputs' running statistics start
  empty; a fresh module of its own is the other way in."""
  if module.ego_motion:
    raise ValueError("this visual module already reads the robot's own motion.")
  widened = VisualAdaptationModule(module.cnn.activation, ego_motion=True)
  old = module.state_dict()
  weight_ih = old.pop("gru.weight_ih")
  missing, unexpected = widened.load_state_dict(old, strict=False)
  assert not unexpected, unexpected
  assert all(k == "gru.weight_ih" or k.startswith("ego_normalizer.") for k in missing)
  with torch.no_grad():
    widened.gru.weight_ih.zero_()
    widened.gru.weight_ih[:, : weight_ih.shape[1]] = weight_ih
  return widened.to(weight_ih.device)


def head_estimate(out: VisualOutput) -> tuple[torch.Tensor, torch.Tensor]:
  """What the head aims at: the ball estimate [B, 3] (trunk frame) and whether the
  module sees the ball [B] (its visibility logit above 0)."""
  return out.aux["ball_pos"], out.ball_visible[..., 0] > 0.0


def privileged_estimate(out: VisualOutput) -> torch.Tensor:
  """The module's estimate of the privileged observation [..., 11], in its layout:
  obstacle entries read 0 where the module finds no obstacle, as the truth does."""
  present = (out.obstacle_present > 0.0).float()  # [..., 1]
  aux = out.aux
  return torch.cat(
    [
      aux["ball_pos"],
      aux["ball_vel"],
      aux["obstacle_pos"] * present,
      aux["obstacle_vel"] * present,
      present,
    ],
    dim=-1,
  )


def true_ball_out_of_view(
  out: VisualOutput,
  true_ball_pos: torch.Tensor,
  in_view: torch.Tensor,
  encode: Callable[[torch.Tensor], torch.Tensor],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
  """The paper's protocol for a frame where the ball is out of the camera's view
  (``in_view`` [B] false): the true ball position [B, 3] replaces the module's
  estimate of it, and only it, and the phase-1 ``encode`` maps that estimate to the
  latent the actor was trained on. Returns the latent [B, d_z] (the module's own
  where the ball is in view), the point the head aims at [B, 3] and whether the
  head trusts it [B] (always: out of view it is the truth)."""
  shown = in_view.to(device=out.z.device, dtype=torch.bool).unsqueeze(-1)  # [B, 1]
  substituted = privileged_estimate(out)
  substituted[:, BALL_POS] = true_ball_pos
  z = torch.where(shown, out.z, encode(substituted))
  ball_pos = torch.where(shown, out.aux["ball_pos"], true_ball_pos)
  return z, ball_pos, torch.ones_like(shown[:, 0])


def require_latent_source(name: str) -> None:
  """Refuse a latent source this version does not know."""
  if name not in LATENT_SOURCES:
    raise ValueError(f"unknown latent source '{name}': {' or '.join(LATENT_SOURCES)}.")


def estimate_with_ball(out: VisualOutput, ball_pos: torch.Tensor) -> torch.Tensor:
  """The module's privileged estimate [B, 11] with ``ball_pos`` [B, 3] (the point
  the head aims at: the module's, or the truth under the paper's protocol) as its
  ball position."""
  estimate = privileged_estimate(out)
  estimate[:, BALL_POS] = ball_pos
  return estimate


def acting_estimate(
  out: VisualOutput,
  out_of_view: str,
  true_ball_pos: torch.Tensor,
  in_view: torch.Tensor,
  encode: Callable[[torch.Tensor], torch.Tensor],
  latent_source: LatentSource = "module",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
  """What a deployable policy acts on under an out-of-view mode: the latent, the
  point the head aims at and whether the head trusts it. ``none``: the module's own
  (depth only); ``ground-truth``: :func:`true_ball_out_of_view`. With
  ``latent_source = encoder`` the latent is the phase-1 ``encode`` on that estimate
  at every frame instead of the module's projection. Evaluation and phase-2
  training both act through this, so the student trains as it is judged."""
  require_latent_source(latent_source)
  if out_of_view == "ground-truth":
    z, ball_pos, visible = true_ball_out_of_view(out, true_ball_pos, in_view, encode)
  else:
    z, (ball_pos, visible) = out.z, head_estimate(out)
  if latent_source == "encoder":
    z = encode(estimate_with_ball(out, ball_pos))
  return z, ball_pos, visible


def oracle_estimate(
  out: VisualOutput,
  out_of_view: str,
  truth: torch.Tensor,
  in_view: torch.Tensor,
  encode: Callable[[torch.Tensor], torch.Tensor],
  oracle: tuple[str, ...],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
  """A perception ablation: the module's estimate, the out-of-view mode applied,
  with the privileged terms named in ``oracle`` replaced by ``truth`` [B, 11], and
  the phase-1 ``encode`` on it as the latent at every frame (in view too, where
  :func:`acting_estimate` takes the module's own latent); ``("none",)`` replaces no
  term and changes the latent only (the ``encoder`` latent source). Which estimate
  errors cost a trial is then measured by which terms, made true, rescue it.
  Returns what :func:`acting_estimate` does, and the estimate itself [B, 11]."""
  # The out-of-view mode's aim point is the estimate's ball position.
  _, ball_pos, visible = acting_estimate(
    out, out_of_view, truth[:, BALL_POS], in_view, encode
  )
  estimate = estimate_with_ball(out, ball_pos)
  for name in oracle:
    if name == ORACLE_NONE:
      continue  # the control: no term true, the encoder's latent all the same
    where = privileged_slice(name)
    estimate[:, where] = truth[:, where]
  if "ball_pos" in oracle:
    visible = torch.ones_like(visible)
  return encode(estimate), estimate[:, BALL_POS], visible, estimate


def split_privileged(privileged: torch.Tensor) -> dict[str, torch.Tensor]:
  """The privileged observation [..., 11] cut into the auxiliary targets and the
  presence flag (key ``present``)."""
  out = {name: privileged[..., privileged_slice(name)] for name in AUX_DIMS}
  out["present"] = privileged[..., OBSTACLE_PRESENT.start]
  return out
