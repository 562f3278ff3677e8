"""Named obstacle-avoidance variants of the obstacle stages, as rows of one table.

The paper's 25 reward terms and our imitation term (``paper``) stay the reference.
Measured on it (issue 25): the actor's action barely moves when the blocker's
privileged position moves 0.3 m (0.007 after stage 2, against 0.08 after stage
1), because the imitation term pulls it on every state toward a stage-0 teacher
that reads the obstacle as absent, and the reward pays obstacles on contact only,
while the three ball-tracking terms point straight at the target, through the
blocker. Each variant changes one or both of those causes:

- ``gated``: the imitation term is switched off on the samples where an obstacle
  is near the robot, so the teacher is imitated only where it knows what to do;
- ``detour``: ``gated``, and the reward pays for going around: the tracking terms
  reward the commanded ball velocity bent around a blocking obstacle (the actor
  still observes the straight command, so only its obstacle inputs tell it where
  the bend is), and dense proximity costs on robot and ball, of the size of what
  the tracking terms pay, give a slope before any contact;
- ``masked``: ``detour``'s rewards, and the imitation term on every sample, but with
  the student too reading the state with the obstacle absent: it asks the student
  to dribble as the teacher does where there is no obstacle and puts no pull at
  all on how the student answers one. Measured (``dribble probe``, training's
  logged sensitivity): under ``detour`` the sensitivity still fell 0.055 to 0.009
  in 30 iterations, the gate notwithstanding: most samples of a stage-2 episode
  have the blocker farther than the gate, ahead or already passed, and there the
  term still teaches that the obstacle does not matter. Under ``masked`` it fell
  more slowly (0.055 to 0.047 in 40 iterations) but episodes ended in falls more
  often (49% against 32%): the term had protected balance near the blocker;
- ``guided``: ``detour``'s rewards, the imitation term on every sample, and the
  teacher told the command bent around the blocker (the same bend the rewards pay
  for, computed from the observations): its answer depends on where the obstacle
  is, so matching it means reading the obstacle, and the student learns the way
  round by imitation of a dribbler that can already follow a bent command, with
  the balance the term protects. Measured: the sensitivity fell all the same
  (0.053 to 0.013 in 27 iterations; to 0.007 with a 6.6x step size or the term
  10x);
- ``guided-near``: ``guided``, the bend also held while the ball is beside or
  against the obstacle and not past it, where most near-obstacle steps are;
- ``dagger``: ``guided-near``, and the stage's first 60 iterations learn by
  DAgger's supervised update alone (the imitation term, no PPO surrogate): by
  regression alone on the guided teacher a student's response rose to 0.1 in
  about 1,000 updates, where beside PPO it only fell;
- ``firm``: ``dagger`` with obstacle costs three times as strong and the ball's
  ramp reaching 0.6 m outside touching: under ``dagger``'s fine-tune the ball
  still touched the blocker in most static trials where the robot did (issue 25,
  development seeds), passing it with a median 0.35 m of clearance, so the
  costs steer the ball wider before the robot follows it in;
- ``wide``: ``firm`` with the costs twice as strong again and the robot's ramp
  reaching 0.8 m outside touching: with the module in the loop the actor reads
  the blocker (``dribble probe`` 0.10-0.13) but still touched it in 28-29% of
  static development trials at ``firm``'s costs (issue 25, session 17), so the
  slope that makes passing wide pay starts earlier and is steeper;
- ``steer``: ``firm`` and a cost on the ball rolling at a blocking obstacle
  (``rewards.ball_toward_obstacle``): ``wide``'s steeper costs on where robot and
  ball are took the actor's response to the blocker back down and touched it as
  often (session 18), so this pays for where the ball is going instead, from
  2 m out, where a small turn still takes it clear;
- ``halt``: ``firm``, and an episode ends when the robot touches a static blocker
  (``terminations.robot_touched_blocker``): of the static development trials the
  adopted policy fell in, two thirds had touched the blocker (issue 25, session
  20), and ``firm``'s two dense costs (about -0.4 to -0.5 each per episode) are
  small against an episode's return of about 100; an end makes a touch cost the whole rest of it;
- ``bent``: ``firm``, and the actor itself reads the command bent around the
  obstacle it is given, as the rewards and the teacher bend it: 150-iteration
  fine-tunes did not find the way round by themselves (session 20), so the way
  round is in the input and the actor has only to follow it; the imitation term
  then compares student and teacher on one and the same command. Deployed, the
  bend is taken around the visual module's obstacle estimate.
- ``around``: ``firm``, and the robot's own way to the ball goes around the blocker:
  while the blocker stands on the robot's straight way to the ball, the term that
  makes the robot face the ball (``robot_ball_yaw``) pays for facing a waypoint
  0.8 m beside the blocker instead, and the imitation term is off on those samples
  (the stage-0 teacher would walk straight at the ball). Measured before it (issue
  25, session 22, development seeds): in the static trials where the robot touched
  the blocker, the ball was beside it or past it in all 16, and the robot's straight
  way to the ball ran within touching of it in 9 (in 15 of 16 with the ball bent
  wide): the ball went around, the robot cut the corner.
- ``bent-around``: ``bent`` and ``around`` together. Told the bent command, the
  actor takes the ball wide, and then the robot's straight way to the ball ran
  within touching of the blocker in 15 of its 15 touching trials (session 22): the
  corner ``around`` pays to walk round.
- ``around-strong``: ``around``, and a term of its own (``rewards.robot_way_round``,
  weight 10) pays for facing the waypoint on the steps where the robot's way to
  the ball is blocked: ``around``'s bend of the yaw term changed its pay by about
  1.4 per 30 s of static scenes (session 22), too little to move PPO. On the
  shipped actor's static states this term pays up to 14 per 30 s for facing the
  waypoint, where ``around``'s bent yaw term pays up to 2.7.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from mjlab.envs import ManagerBasedRlEnvCfg
from mjlab.managers.reward_manager import RewardTermCfg
from mjlab.managers.termination_manager import TerminationTermCfg

from dribblelab.scene.ball import BALL_RADIUS
from dribblelab.scene.obstacle import OBSTACLE_RADIUS
from dribblelab.spec import AVOIDANCE_NAMES, BLOCKER_CONTACT_END, AvoidanceName
from dribblelab.tasks.dribble.mdp import rewards, terminations

ROBOT_HALF_WIDTH_M = 0.25
"""About the T1's trunk-and-arms half width: a robot centre this far outside the
obstacle's surface is about touching it."""


@dataclass(frozen=True)
class AvoidanceVariant:
  imitation_gate_m: float | None = None
  """The imitation term is off on samples whose obstacle is present and within this
  planar distance of the robot; None: on everywhere (the reference)."""
  imitation_student_masked: bool = False
  """The imitation term compares the student's action on the state with the
  obstacle absent (not on the state it acts on) with the teacher's."""
  imitation_detour: bool = False
  """The teacher is told the command bent by ``detour_clearance_m`` around a
  blocking obstacle."""
  detour_clearance_m: float = 0.0
  """> 0: the ball-velocity and heading tracking terms pay for the command bent to
  pass this far beside a blocking obstacle's centre."""
  detour_near_m: float = 0.0
  """> 0: the bend also holds while the ball is this near the obstacle and not past
  it (:func:`policy.command_bend.detour_velocity`'s ``near_m``)."""
  imitation_warmup_iterations: int = 0
  """The stage's first iterations learn by the imitation term alone (DAgger's
  supervised update, ``train.dagger.DaggerPPO``); PPO after them."""
  proximity_weight: float = 0.0
  """Weight (< 0) of the robot-obstacle and ball-obstacle proximity costs, each a
  ramp from 0 (0.5 m, ball 0.4 m, outside touching) to 1 (touching). For scale:
  the three tracking terms pay at most 7 per second."""
  robot_proximity_reach_m: float = 0.5
  """How far outside touching the robot's proximity cost starts."""
  ball_proximity_reach_m: float = 0.4
  """How far outside touching the ball's proximity cost starts."""
  heading_weight: float = 0.0
  """Weight (< 0) of the cost on the ball rolling at a blocking obstacle
  (``rewards.ball_toward_obstacle``, in [0, 1]); 0: none."""
  blocker_contact_ends: bool = False
  """An episode ends (a termination, not a time-out: nothing is bootstrapped
  past it) when the robot touches a static blocker."""
  actor_bends_command: bool = False
  """The actor itself reads the command bent as the rewards and the teacher bend it
  (``detour_clearance_m``, ``detour_near_m``), around the obstacle it is given: the
  truth in phase 1, the visual module's estimate once deployed
  (:mod:`policy.command_bend`)."""
  robot_detour_clearance_m: float = 0.0
  """> 0: while the obstacle blocks the robot's own straight way to the ball, the
  robot-ball yaw term pays for facing a waypoint this far beside the obstacle's
  centre (:func:`policy.command_bend.robot_way_to_ball`)."""
  imitation_gate_robot_way: bool = False
  """The imitation term is off on samples where the obstacle blocks the robot's own
  straight way to the ball (:func:`policy.command_bend.robot_way_blocked`)."""
  robot_way_weight: float = 0.0
  """> 0: weight of ``rewards.robot_way_round``, paid for facing the waypoint while
  the obstacle blocks the robot's way to the ball; 0: none."""


ROBOT_DETOUR_CLEARANCE_M = OBSTACLE_RADIUS + ROBOT_HALF_WIDTH_M + 0.33
"""The ``around`` variant's waypoint for the robot: 0.8 m from the blocker's centre,
a third of a metre outside touching (the touching trials' robots passed at
0.41-0.55 m)."""

_GUIDED_NEAR = AvoidanceVariant(
  imitation_detour=True,
  detour_clearance_m=0.9,
  detour_near_m=0.9,
  proximity_weight=-4.0,
)
_DAGGER = replace(_GUIDED_NEAR, imitation_warmup_iterations=60)
_FIRM = replace(_DAGGER, proximity_weight=-12.0, ball_proximity_reach_m=0.6)

AVOIDANCE_VARIANTS: dict[str, AvoidanceVariant] = {
  "paper": AvoidanceVariant(),
  "gated": AvoidanceVariant(imitation_gate_m=1.5),
  "detour": AvoidanceVariant(
    imitation_gate_m=1.5, detour_clearance_m=0.9, proximity_weight=-4.0
  ),
  "masked": AvoidanceVariant(
    imitation_student_masked=True, detour_clearance_m=0.9, proximity_weight=-4.0
  ),
  "guided": AvoidanceVariant(
    imitation_detour=True, detour_clearance_m=0.9, proximity_weight=-4.0
  ),
  "guided-near": _GUIDED_NEAR,
  "dagger": _DAGGER,
  "firm": _FIRM,
  "wide": replace(_FIRM, proximity_weight=-24.0, robot_proximity_reach_m=0.8),
  "steer": replace(_FIRM, heading_weight=-6.0),
  "halt": replace(_FIRM, blocker_contact_ends=True),
  "bent": replace(_FIRM, actor_bends_command=True),
  "around": replace(
    _FIRM,
    robot_detour_clearance_m=ROBOT_DETOUR_CLEARANCE_M,
    imitation_gate_robot_way=True,
  ),
  "bent-around": replace(
    _FIRM,
    actor_bends_command=True,
    robot_detour_clearance_m=ROBOT_DETOUR_CLEARANCE_M,
    imitation_gate_robot_way=True,
  ),
  "around-strong": replace(
    _FIRM,
    robot_detour_clearance_m=ROBOT_DETOUR_CLEARANCE_M,
    imitation_gate_robot_way=True,
    robot_way_weight=10.0,
  ),
}
assert tuple(AVOIDANCE_VARIANTS) == AVOIDANCE_NAMES, "one row per name of spec"


def avoidance_variant(name: AvoidanceName | str) -> AvoidanceVariant:
  if name not in AVOIDANCE_VARIANTS:
    raise KeyError(
      f"unknown avoidance variant '{name}': choose one of {list(AVOIDANCE_VARIANTS)}."
    )
  return AVOIDANCE_VARIANTS[name]


def apply_avoidance(cfg: ManagerBasedRlEnvCfg, name: AvoidanceName | str) -> None:
  """Change ``cfg``'s reward table, in place, to variant ``name``'s."""
  variant = avoidance_variant(name)
  if variant.detour_clearance_m > 0.0:
    for term in ("ball_velocity_tracking", "ball_heading_tracking"):
      cfg.rewards[term].params["detour_clearance"] = variant.detour_clearance_m
      cfg.rewards[term].params["detour_near"] = variant.detour_near_m
  if variant.robot_detour_clearance_m > 0.0:
    cfg.rewards["robot_ball_yaw"].params["detour_clearance"] = (
      variant.robot_detour_clearance_m
    )
  if variant.robot_way_weight > 0.0:
    cfg.rewards["robot_way_round"] = RewardTermCfg(
      func=rewards.robot_way_round,
      weight=variant.robot_way_weight,
      params={
        "clearance": variant.robot_detour_clearance_m,
        "std": cfg.rewards["robot_ball_yaw"].params["std"],
      },
    )
  if variant.proximity_weight != 0.0:
    robot_touch = OBSTACLE_RADIUS + ROBOT_HALF_WIDTH_M
    ball_touch = OBSTACLE_RADIUS + BALL_RADIUS
    cfg.rewards["robot_obstacle_proximity"] = RewardTermCfg(
      func=rewards.obstacle_proximity,
      weight=variant.proximity_weight,
      params={
        "subject": "robot",
        "inner": robot_touch,
        "outer": robot_touch + variant.robot_proximity_reach_m,
      },
    )
    cfg.rewards["ball_obstacle_proximity"] = RewardTermCfg(
      func=rewards.obstacle_proximity,
      weight=variant.proximity_weight,
      params={
        "subject": "ball",
        "inner": ball_touch,
        "outer": ball_touch + variant.ball_proximity_reach_m,
      },
    )
  if variant.heading_weight != 0.0:
    cfg.rewards["ball_toward_obstacle"] = RewardTermCfg(
      func=rewards.ball_toward_obstacle, weight=variant.heading_weight
    )
  if variant.blocker_contact_ends:
    cfg.terminations[BLOCKER_CONTACT_END] = TerminationTermCfg(
      func=terminations.robot_touched_blocker,
      params={"sensor_name": "robot_obstacle_contact"},
    )
