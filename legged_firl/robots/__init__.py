"""legged_firl.robots."""
