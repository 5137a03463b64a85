"""legged_firl.eval."""
