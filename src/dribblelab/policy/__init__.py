"""Networks: privileged encoder + actor, visual adaptation module, deployable policy."""
