"""legged_firl.terrain."""
