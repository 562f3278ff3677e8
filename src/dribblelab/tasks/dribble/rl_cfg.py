"""rsl_rl configuration of the phase-1 policy, shared by `dribble train` and by
mjlab's own ``train`` on the dribbling tasks."""

from dataclasses import dataclass

from mjlab.rl import RslRlModelCfg, RslRlOnPolicyRunnerCfg, RslRlPpoAlgorithmCfg

from dribblelab.policy.actor import LATENT_DIM
from dribblelab.train.dagger import IMITATION_COEF_DEFAULT

ACTION_INIT_STD = 0.5
"""Initial std of the action distribution, in units of the 0.25 rad action scale.

Measured on the CPU (docs/benchmarks.md): with mjlab's usual 1.0, the exploration
noise alone costs more action-rate penalty than the positive terms pay early on,
the return per step is negative, and stage 0 learned to fall sooner (mean episode
length 53 -> 39 steps over 150 iterations). With 0.5 the return is positive and
episodes grew (62 -> 93 steps over the first 30 iterations)."""


@dataclass
class PrivilegedActorCfg(RslRlModelCfg):
  latent_dim: int = LATENT_DIM
  """Size of the privileged latent z (the paper: 64)."""
  encoder_hidden_dims: tuple[int, ...] = (128,)
  """Hidden layers of the privileged encoder MLP."""
  class_name: str = "dribblelab.policy.actor:PrivilegedEncoderModel"


@dataclass
class DaggerPpoCfg(RslRlPpoAlgorithmCfg):
  imitation_coef: float = IMITATION_COEF_DEFAULT
  """lambda_imit: weight of the imitation term toward the stage-0 teacher."""
  class_name: str = "dribblelab.train.dagger:DaggerPPO"


def dribble_runner_cfg() -> RslRlOnPolicyRunnerCfg:
  return RslRlOnPolicyRunnerCfg(
    actor=PrivilegedActorCfg(
      hidden_dims=(512, 256, 128),
      activation="elu",
      obs_normalization=True,
      distribution_cfg={
        "class_name": "GaussianDistribution",
        "init_std": ACTION_INIT_STD,
        "std_type": "scalar",
      },
    ),
    critic=RslRlModelCfg(
      hidden_dims=(512, 256, 128), activation="elu", obs_normalization=True
    ),
    algorithm=DaggerPpoCfg(entropy_coef=0.01, learning_rate=1.0e-3),
    obs_groups={"actor": ("actor", "privileged"), "critic": ("critic",)},
    experiment_name="dribble_t1",
    logger="tensorboard",
    save_interval=50,
    num_steps_per_env=24,
    max_iterations=10_000,
  )
