"""legged_firl.sim."""
