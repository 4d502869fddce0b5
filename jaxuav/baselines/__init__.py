"""Non-learning planners: the hand-written reference controller, uniform random actions, and a
particle-swarm receding-horizon planner on the true state (the optimisation baseline)."""

from jaxuav.baselines.pso import (PSOCarry, PSOConfig, plan, plan_return, pso_policy,
                                  pso_rollout_stats)
from jaxuav.baselines.reference import (ObsView, ReferenceConfig, decode_obs, random_action,
                                        random_policy, reference_action, reference_policy)

__all__ = ["reference_action", "reference_policy", "random_action", "random_policy",
           "ReferenceConfig", "ObsView", "decode_obs",
           "PSOConfig", "PSOCarry", "plan", "plan_return", "pso_policy", "pso_rollout_stats"]
