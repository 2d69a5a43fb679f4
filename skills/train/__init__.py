"""PPO training of the goal-conditioned policy (rsl-rl-lib) and its checkpoints."""
