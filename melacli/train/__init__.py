"""Training: SAC, the replay buffer, the loop, the stage runners, metrics and run configs."""
