"""legged_firl.estimation."""
