"""rsl_rl configuration of the phase-1 policy, shared by `dribble train` and by
mjlab's own ``train`` on the dribbling tasks."""

from dataclasses import dataclass

from mjlab.rl import RslRlModelCfg, RslRlOnPolicyRunnerCfg, RslRlPpoAlgorithmCfg
from mjlab.rl.runner import MjlabOnPolicyRunner

from dribblelab.errors import DribbleError
from dribblelab.policy.actor import (
  ACTIVATION,
  ACTOR_OBS_GROUPS,
  ENCODER_HIDDEN_DIMS,
  HIDDEN_DIMS,
  LATENT_DIM,
  action_distribution_cfg,
)
from dribblelab.spec import IMITATION_COEF_DEFAULT


@dataclass
class PrivilegedActorCfg(RslRlModelCfg):
  latent_dim: int = LATENT_DIM
  """Size of the privileged latent z (the paper: 64)."""
  encoder_hidden_dims: tuple[int, ...] = ENCODER_HIDDEN_DIMS
  """Hidden layers of the privileged encoder MLP."""
  command_bend_m: float = 0.0
  """> 0: the actor reads the command bent this far around the obstacle it is given
  (the ``bent`` avoidance variant, :mod:`policy.command_bend`); 0: the paper's."""
  command_bend_near_m: float = 0.0
  """The bend also holds while the ball is this near the obstacle."""
  class_name: str = "dribblelab.policy.actor:PrivilegedEncoderModel"


@dataclass
class DaggerPpoCfg(RslRlPpoAlgorithmCfg):
  imitation_coef: float = IMITATION_COEF_DEFAULT
  """lambda_imit: weight of the imitation term toward the stage-0 teacher."""
  imitation_gate_m: float | None = None
  """The imitation term is off on samples with an obstacle this near the robot
  (an avoidance variant, ``tasks.dribble.avoidance``); None: on everywhere."""
  imitation_student_masked: bool = False
  """The student, like the teacher, reads the state with the obstacle absent in
  the imitation term (an avoidance variant)."""
  imitation_detour_m: float | None = None
  """The teacher reads the command bent to pass this far beside a blocking
  obstacle (an avoidance variant); None: the command as it is."""
  imitation_detour_near_m: float = 0.0
  """The teacher's bend also holds while the ball is this near the obstacle."""
  imitation_gate_robot_way: bool = False
  """The imitation term is off on samples where the obstacle blocks the robot's own
  straight way to the ball (an avoidance variant)."""
  imitation_warmup_iterations: int = 0
  """The stage's first iterations update the actor by the imitation term alone
  (DAgger's supervised update) and the critic by its value loss."""
  imitation_warmup_lr: float = 5.0e-4
  """The fixed step size of those iterations."""
  init_checkpoint: str | None = None
  """The previous stage's checkpoint, whose actor and critic the stage starts from
  (mjlab's own ``train``; `dribble train` finds it in the run directory)."""
  freeze_encoder: bool = False
  """Keep the privileged encoder as loaded (the robust fine-tune)."""
  teacher_checkpoint: str | None = None
  """The frozen stage-0 teacher of stages 1-3 and the robust fine-tune: given
  here, mjlab's own ``train Dribble-T1-Stage2 --agent.algorithm.teacher-checkpoint
  PATH`` (with ``--gpu-ids``) trains the stage with it attached."""
  update_precision: str = "fp32"
  """fp32, or bf16 with each model's output layer in fp32 (``train.mixed_precision``)."""
  class_name: str = "dribblelab.train.dagger:DaggerPPO"


def dribble_runner_cfg() -> RslRlOnPolicyRunnerCfg:
  return RslRlOnPolicyRunnerCfg(
    actor=PrivilegedActorCfg(
      hidden_dims=HIDDEN_DIMS,
      activation=ACTIVATION,
      obs_normalization=True,
      distribution_cfg=action_distribution_cfg(),
    ),
    critic=RslRlModelCfg(
      hidden_dims=HIDDEN_DIMS, activation=ACTIVATION, obs_normalization=True
    ),
    algorithm=DaggerPpoCfg(entropy_coef=0.01, learning_rate=1.0e-3),
    obs_groups={**ACTOR_OBS_GROUPS, "critic": ("critic",)},
    experiment_name="dribble_t1",
    logger="tensorboard",
    save_interval=50,
    num_steps_per_env=24,
    max_iterations=10_000,
  )


class TeacherRequiredRunner(MjlabOnPolicyRunner):
  """The runner mjlab's own ``train`` gets for stages 1-3 and the robust fine-tune:
  it refuses to learn unless the agent config names the teacher
  (``algorithm.teacher_checkpoint``).

  Those stages are DAgger-regularised toward the frozen stage-0 teacher, and only
  `dribble train` loads one (the teacher and the stage N-1 initialisation live in a
  run directory mjlab knows nothing of); without it mjlab would train plain PPO
  from random weights and call it stage N. Playing a checkpoint needs no teacher,
  so only :meth:`learn` refuses."""

  def learn(self, *args, **kwargs):
    if getattr(self.alg, "teacher", None) is None:
      raise DribbleError(
        "dribbling stages 1-3 and the robust fine-tune train toward the frozen "
        "stage-0 teacher: pass it to mjlab's `train` as "
        "--agent.algorithm.teacher-checkpoint PATH (and the previous stage as "
        "--agent.algorithm.init-checkpoint PATH), or run `dribble train --stage N "
        "--run-dir RUN` (N in 1-3 or robust; or `dribble curriculum --run-dir RUN`)."
      )
    return super().learn(*args, **kwargs)
