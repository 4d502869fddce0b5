"""The 3D multi-UAV world, split by concern: `types` (EnvParams, EnvState), `generator`
(random scenarios), `dynamics` (point-mass motion), `sensing` (observations, rays, the
critic's global state), `obs_layout` (the observation's one definition, and its SI decoder),
`coverage`, `reward`, `env` (UAVEnv), `safety` (the safety filter), `summary` (episode reports),
`viewer` and `replay` (pictures)."""

from jaxuav.envs.uav.env import UAVEnv
from jaxuav.envs.uav.obs_layout import ObsLayout
from jaxuav.envs.uav.types import EnvParams, EnvState

__all__ = ["UAVEnv", "EnvParams", "EnvState", "ObsLayout"]
