"""The task's protocol facts, shared by the tasks and by evaluation.

Conditions, radii, the horizon, obstacle modes, the privileged observation's
layout and the blocked predicate. This module imports nothing heavy (no torch, no
simulator): :func:`is_blocked` works on numpy arrays and torch tensors alike.
"""

from __future__ import annotations

from typing import Any, Literal, get_args

Condition = Literal["no_obstacle", "static", "attacker"]
CONDITIONS: tuple[Condition, ...] = get_args(Condition)
"""The paper's evaluation conditions, in its table order."""
SEGMENTS: tuple[str, ...] = ("all", "unblocked", "blocked")
"""Time-step subsets of the velocity diagnostic."""
HORIZON_S = 30.0
"""Trial timeout; failed trials count at this time in T2T-C (the paper)."""
SUCCESS_RADIUS_M = 0.75
"""Ball-target distance that counts as reaching the target (the paper)."""
IDENTITY_DEFAULTS: dict[str, Any] = {"oracle": [], "command_bend_m": 0.0}
"""Keys of an evaluation's ``protocol.json`` newer than some folders', with the
value every evaluation had before the key existed."""

AvoidanceName = Literal[
  "paper",
  "gated",
  "detour",
  "masked",
  "guided",
  "guided-near",
  "dagger",
  "firm",
  "wide",
  "steer",
  "halt",
  "bent",
  "around",
  "bent-around",
  "around-strong",
]
"""Named obstacle-avoidance variants of stages 2-3 (``tasks.dribble.avoidance``):
``paper`` is the paper's 25 reward terms and our imitation term, unchanged."""
AVOIDANCE_NAMES: tuple[AvoidanceName, ...] = get_args(AvoidanceName)

CnnPrecisionName = Literal["auto", "fp32", "bf16"]
"""How phase 2 computes the visual module's CNN: ``fp32`` (the path of sessions 1-11),
``bf16`` (CPU autocast, fp32 weights, the frames in calls of 64) or ``auto`` (bf16
where the CPU multiplies bf16 in hardware, fp32 elsewhere and on CUDA)."""
CNN_PRECISION_NAMES: tuple[CnnPrecisionName, ...] = get_args(CnnPrecisionName)

CnnActivation = Literal["elu", "relu"]
"""The nonlinearity after each of the visual module's CNN layers: ``elu`` (the
project's module of sessions 1-23, every shipped one) or ``relu`` (the same layers;
phase 2's update and acting pass cost less on a CPU, issue 28). A phase-2
checkpoint records its own, and every later use of it builds that one."""
CNN_ACTIVATIONS: tuple[CnnActivation, ...] = get_args(CnnActivation)

UpdatePrecisionName = CnnPrecisionName
"""The same three names for how phase 1's PPO update computes its MLPs: ``fp32``
(the path of sessions 1-14), ``bf16`` (CPU autocast on fp32 weights, each model's
output layer in fp32; ``train.mixed_precision``) or ``auto`` (bf16 on a CPU with
bf16 matrix units)."""

LatentSource = Literal["module", "encoder"]
"""Where a deployable policy's latent comes from. ``module`` (the paper): the visual
module's own projection f_proj. ``encoder``: the phase-1 privileged encoder on the
module's state estimate (its auxiliary heads, presence thresholded), the kind of
input the robust fine-tune trained the actor on (issue 25); still depth only."""
LATENT_SOURCES: tuple[LatentSource, ...] = get_args(LatentSource)

ObstacleMode = Literal["absent", "static", "attacker"]
OBSTACLE_MODE_IDS: dict[str, int] = {"absent": 0, "static": 1, "attacker": 2}
"""Integer id of each obstacle mode, as the scene sampler stores it."""
ATTACKER_MODE = OBSTACLE_MODE_IDS["attacker"]
STATIC_MODE = OBSTACLE_MODE_IDS["static"]

PRIVILEGED_LAYOUT: dict[str, int] = {
  "ball_pos": 3,
  "ball_vel": 3,
  "obstacle_pos": 2,
  "obstacle_vel": 2,
  "obstacle_present": 1,
}
"""Terms of the privileged group, in order, with their sizes (the task's
``_privileged_terms``; a test holds the two together)."""
OBSTACLE_TERMS = ("obstacle_pos", "obstacle_vel", "obstacle_present")
"""The privileged terms that describe the obstacle; all read 0 when it is absent."""


def privileged_slice(name: str) -> slice:
  """Where term ``name`` lies in the privileged observation's last axis."""
  start = 0
  for term, dim in PRIVILEGED_LAYOUT.items():
    if term == name:
      return slice(start, start + dim)
    start += dim
  raise KeyError(
    f"'{name}' is not a privileged term; the terms are {list(PRIVILEGED_LAYOUT)}."
  )


PRIVILEGED_DIM = sum(PRIVILEGED_LAYOUT.values())
"""Size of the privileged group (11)."""
PROPRIO_DIM = 73
"""Size of the actor's proprioceptive group (the task's ``_actor_terms``; a test
holds the two together)."""

BALL_COMMAND = slice(PROPRIO_DIM - 2, PROPRIO_DIM)
"""Where the commanded ball velocity (heading frame, m/s) lies in the actor's
proprioceptive group: its last term (a test holds it to the task)."""

EGO_MOTION = slice(0, BALL_COMMAND.start)
"""The part of the actor's proprioceptive group that says only how the robot itself
moves (gyro, projected gravity, joint positions and velocities, last action, gait
clock): all of it but the ball-velocity command, which reads the true ball. What a
visual module with ``ego_motion`` reads beside its frames."""
EGO_MOTION_DIM = BALL_COMMAND.start

BALL_POS = privileged_slice("ball_pos")
BALL_VEL = privileged_slice("ball_vel")
OBSTACLE_POS = privileged_slice("obstacle_pos")
OBSTACLE_VEL = privileged_slice("obstacle_vel")
OBSTACLE_PRESENT = privileged_slice("obstacle_present")

BLOCK_FORWARD_M = 2.0
"""An obstacle blocks only within this forward distance ahead of the ball."""
BLOCK_LATERAL_M = 0.75
"""An obstacle blocks only within this distance of the ball-to-target line."""


def is_blocked(
  ball_xy: Any, target_xy: Any, obstacle_xy: Any, present: Any = None
) -> Any:
  """The paper's blocked predicate, batched over the leading axes.

  A step is blocked when an active obstacle lies ahead of the ball along the
  ball-to-target direction (forward > 0), before the target (forward < the
  ball-target distance), within 2.0 m forward (inclusive) and within 0.75 m of the
  ball-to-target line (inclusive).

  Works on numpy arrays and torch tensors alike ([..., 2] inputs, [...] boolean
  output). ``present`` (boolean [...]) marks active obstacles; None means all are.
  A ball already on its target has no direction and is never blocked.
  """
  to_target = target_xy - ball_xy
  to_obstacle = obstacle_xy - ball_xy
  distance = (to_target**2).sum(-1) ** 0.5
  has_direction = distance > 1e-9
  safe_distance = distance + (~has_direction) * 1.0
  forward = (to_obstacle * to_target).sum(-1) / safe_distance
  cross = (
    to_target[..., 0] * to_obstacle[..., 1] - to_target[..., 1] * to_obstacle[..., 0]
  )
  lateral = abs(cross) / safe_distance
  blocked = (
    has_direction
    & (forward > 0)
    & (forward <= BLOCK_FORWARD_M)
    & (forward < distance)
    & (lateral <= BLOCK_LATERAL_M)
  )
  if present is not None:
    blocked = blocked & present
  return blocked


CONTROL_DT_S = 0.02
"""The policy's control step, s: the task's physics step times its decimation (the
env config builds its decimation from this; a test holds the two together)."""

TERMINATIONS = ("success", "fall", "ball_lost", "time_out")
BLOCKER_CONTACT_END = "blocker_contact"
"""The ``halt`` variant's termination: the robot touched a static blocker."""
VARIANT_TERMINATIONS = (BLOCKER_CONTACT_END,)
"""Episode ends that only an avoidance variant adds; phase 1's curves count them
beside the paper's."""
TERMINATION_PREFIX = "Episode_Termination/"
"""rsl_rl's tag of each termination: per iteration, a mean over the steps where
some episode ended, not a count."""
ENDS_PREFIX = "Episode_Ends/"
"""This project's runner's tag of each termination: per iteration, how many
episodes it ended (written by ``dribblelab.train.runner.count_episode_ends``).
Shares pooled over several iterations need these counts."""
STUDENT_ENDS_PREFIX = "Student_Ends/"
"""Phase 2's count of the ends of episodes that the student's latent drove, per
termination (and ``episodes``, how many ended), written by
``dribblelab.train.distill.EpisodeEnds``."""

ACTION_INIT_STD = 0.5
"""Initial std of the action distribution, in units of the 0.25 rad action scale.

Measured on the CPU (docs/benchmarks.md): with mjlab's usual 1.0, the exploration
noise alone costs more action-rate penalty than the positive terms pay early on,
the return per step is negative, and stage 0 learned to fall sooner (mean episode
length 53 -> 39 steps over 150 iterations). With 0.5 the return is positive and
episodes grew (62 -> 93 steps over the first 30 iterations)."""

IMITATION_COEF_DEFAULT = 1.0
"""lambda_imit. The squared error is summed over the 21 action dimensions, so at
1.0 a 0.1 rad mean deviation on every joint costs 0.21, the order of PPO's
surrogate and value losses early in a stage: strong enough to hold the stage-0 gait,
weak enough for the new skill to move it."""

ORACLE_NONE = "none"
"""``dribble eval --oracle none``: no privileged term given to the deployable
policy, only the phase-1 encoder's latent on the module's estimate."""

ShippedName = Literal["shipped-privileged", "shipped-deployable", "shipped-stage3"]
"""The policies that ship in the package (``models/manifest.json``).
shipped-privileged: the final privileged policy (since session 16 the avoidance
recipe's robust fine-tune with the ``firm`` obstacle costs, on the simulator's
state); shipped-deployable: camera and joints only (its actor is
shipped-privileged's fine-tuned further with a weaker imitation term, since
session 19; since session 16 its latent is the phase-1 encoder's on the module's
estimate);
shipped-stage3: the curriculum's stage 3, the paper's final privileged policy,
which phase 2 distilled."""
SHIPPED_NAMES: tuple[ShippedName, ...] = get_args(ShippedName)
