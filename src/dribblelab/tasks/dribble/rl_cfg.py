"""rsl_rl runner configuration for mjlab's own ``train`` on the dribbling tasks."""

from mjlab.rl import RslRlModelCfg, RslRlOnPolicyRunnerCfg, RslRlPpoAlgorithmCfg


def dribble_runner_cfg() -> RslRlOnPolicyRunnerCfg:
  return RslRlOnPolicyRunnerCfg(
    actor=RslRlModelCfg(
      hidden_dims=(512, 256, 128),
      activation="elu",
      obs_normalization=True,
      distribution_cfg={
        "class_name": "GaussianDistribution",
        "init_std": 1.0,
        "std_type": "scalar",
      },
    ),
    critic=RslRlModelCfg(
      hidden_dims=(512, 256, 128), activation="elu", obs_normalization=True
    ),
    algorithm=RslRlPpoAlgorithmCfg(entropy_coef=0.01, learning_rate=1.0e-3),
    obs_groups={"actor": ("actor", "privileged"), "critic": ("critic",)},
    experiment_name="dribble_t1",
    logger="tensorboard",
    save_interval=50,
    num_steps_per_env=24,
    max_iterations=10_000,
  )
