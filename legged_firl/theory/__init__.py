"""legged_firl.theory."""
