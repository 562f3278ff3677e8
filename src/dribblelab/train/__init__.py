"""Training: DAgger-regularised PPO, the curriculum runner, phase-2 distillation."""
