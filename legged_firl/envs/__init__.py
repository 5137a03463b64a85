"""legged_firl.envs."""
