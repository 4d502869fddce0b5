"""Environments on one functional contract (`protocol`): the 3D multi-UAV world `UAVEnv` with
its `EnvParams` and `EnvState`, a small 2D `RendezvousEnv`, the auto-reset wrapper, and the
weight-conditioning wrapper (per-episode reward weights, observed by the agents)."""

from jaxuav.env.conditioning import WeightConditioned, WeightDistribution
from jaxuav.env.obs_layout import ObsLayout
from jaxuav.env.protocol import ArraySpec, EpisodeMetric, MultiAgentEnv
from jaxuav.env.rendezvous import RendezvousEnv, RendezvousParams
from jaxuav.env.types import EnvParams, EnvState
from jaxuav.env.uav_env import UAVEnv
from jaxuav.env.wrappers import AutoResetState, AutoResetWrapper, EpisodeStats

__all__ = ["MultiAgentEnv", "ArraySpec", "EpisodeMetric", "ObsLayout", "UAVEnv", "EnvParams",
           "EnvState", "RendezvousEnv", "RendezvousParams", "AutoResetWrapper", "AutoResetState",
           "EpisodeStats", "WeightConditioned", "WeightDistribution"]
