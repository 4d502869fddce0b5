"""Evaluating any policy on any env of the contract: batched rollouts with per-episode
statistics, and single recorded episodes for pictures."""

from jaxuav.evaluation.rollouts import rollout_episode, rollout_stats

__all__ = ["rollout_stats", "rollout_episode"]
