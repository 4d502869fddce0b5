"""The 3D multi-UAV environment: `UAVEnv`, its `EnvParams` and `EnvState`, and auto-reset."""

from jaxuav.env.types import EnvParams, EnvState
from jaxuav.env.uav_env import UAVEnv
from jaxuav.env.wrappers import AutoResetState, AutoResetWrapper, EpisodeStats

__all__ = ["UAVEnv", "EnvParams", "EnvState", "AutoResetWrapper", "AutoResetState",
           "EpisodeStats"]
