"""Learning: gymnasium environments, Stable-Baselines3 baselines and RL compensators (to come)."""
