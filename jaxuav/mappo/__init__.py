"""MAPPO (CTDE and independent PPO): agent, rollout, GAE, losses, update and the trainer."""
