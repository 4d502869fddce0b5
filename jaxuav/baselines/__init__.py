"""Non-learning planners: the hand-written reference controller, uniform random actions, and a
particle-swarm receding-horizon planner on the true state (the optimisation baseline)."""

from jaxuav.baselines.pso import PSOCarry, PSOConfig, plan, plan_return, pso_policy
from jaxuav.baselines.reference import (ReferenceConfig, random_action, random_policy,
                                        reference_action, reference_policy)

__all__ = ["reference_action", "reference_policy", "random_action", "random_policy",
           "ReferenceConfig", "PSOConfig", "PSOCarry", "plan", "plan_return", "pso_policy"]
