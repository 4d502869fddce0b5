"""Non-learning planners: the hand-written reference controller and uniform random actions."""

from jaxuav.baselines.reference import (ObsView, ReferenceConfig, decode_obs, random_action,
                                        random_policy, reference_action, reference_policy)

__all__ = ["reference_action", "reference_policy", "random_action", "random_policy",
           "ReferenceConfig", "ObsView", "decode_obs"]
