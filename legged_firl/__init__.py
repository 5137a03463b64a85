"""legged_firl: risk-aware, direction-aware legged locomotion (Finslerian RL) on mujoco-warp and rsl-rl."""

__version__ = "0.1.0"
