"""legged_firl.rl."""
