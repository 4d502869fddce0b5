"""Non-learning planners and the policy-evaluation helpers they share with learned policies."""

from jaxuav.baselines.evaluate_policy import rollout_episode, rollout_stats
from jaxuav.baselines.reference import (ObsView, ReferenceConfig, decode_obs, random_action,
                                        reference_action, reference_policy)

__all__ = ["reference_action", "reference_policy", "random_action", "ReferenceConfig", "ObsView",
           "decode_obs", "rollout_stats", "rollout_episode"]
