"""Reinforcement learning: the TD3 learner, the replay memory and their checks."""
