"""The env contract (`protocol`) and the wrappers that work on any env of it: auto-reset with
episode statistics, and weight conditioning (per-episode reward weights, observed by the
agents). The environments themselves live in `jaxuav.envs`."""

from jaxuav.env.conditioning import WeightConditioned, WeightDistribution
from jaxuav.env.protocol import ArraySpec, EpisodeMetric, MultiAgentEnv
from jaxuav.env.wrappers import AutoResetState, AutoResetWrapper, EpisodeStats

__all__ = ["MultiAgentEnv", "ArraySpec", "EpisodeMetric", "AutoResetWrapper", "AutoResetState",
           "EpisodeStats", "WeightConditioned", "WeightDistribution"]
