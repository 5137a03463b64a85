"""legged_firl.cost."""
