"""A short weight-conditioned run on an easy scenario (2 UAVs, no obstacles) honours ω at
evaluation: flown on the same scenarios, a large coverage weight covers more ground and earns
more of the coverage-weighted return than the same policy told that time matters, by more than
the paired 95% CIs. About 30 s on 2 CPU cores.

What it does not assert, measured (seeds 0-3): that the time weight makes the UAVs arrive
sooner. At 128,000 env steps that held for seed 0 only, before and after the recurrent
backward pass was rewritten (float rounding alone moves a run this short); at 256,000 every
UAV arrives at either weight, and the time weight arrived sooner in 2 of 4 seeds, by under a
step. At this budget the policy learns to use the coverage weight, not the time weight."""

import jax
import numpy as np
import pytest

from conftest import train_in_one_program
from jaxuav.algorithms import make_algorithm
from jaxuav.config import load
from jaxuav.stats import mean_ci
from jaxuav.policy import Policy
from jaxuav.registry import make_env

EASY = ["total_timesteps=256000", "num_envs=16", "num_steps=100", "env.max_steps=100",
        "env.num_uavs=2", "env.num_obstacles=0", "fc_size=64", "rnn_size=32", "ent_coef=0",
        "weights=conditioned"]
TIME, COVERAGE = [0.9, 0.05, 0.05], [0.05, 0.05, 0.9]


@pytest.mark.slow
@pytest.mark.xla_defaults
def test_changing_the_weights_at_evaluation_changes_behaviour_as_asked():
    config = load(None, EASY)
    state, _ = train_in_one_program(config)
    policy = Policy(config, make_algorithm(config).actor_spec(), state.params["actor"])
    env, params = make_env(config), config.env_params()
    key = jax.random.key(9)  # the same 1,000 scenarios at both weights: paired differences
    fast = policy.rollout(env, params, key, 1000, weights=TIME, shielded=False)
    wide = policy.rollout(env, params, key, 1000, weights=COVERAGE, shielded=False)
    assert fast["arrivals"].mean() > 0.9 and wide["arrivals"].mean() > 0.9  # it learned

    more = mean_ci(wide["coverage"] - fast["coverage"])
    assert more["ci95"][0] > 0, more

    def utility(weights, stats):  # the ω-weighted return of each episode
        return stats["components"] @ np.asarray(weights)

    better = mean_ci(utility(COVERAGE, wide) - utility(COVERAGE, fast))
    assert better["ci95"][0] > 0, better
