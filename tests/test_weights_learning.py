"""A short weight-conditioned run on an easy scenario (2 UAVs, no obstacles) honours ω at
evaluation: flown on the same scenarios, a large coverage weight covers more ground and a
large time weight arrives sooner, by more than the paired 95% CIs. About 20 s on 2 CPU cores."""

import jax
import numpy as np
import pytest

from conftest import train_in_one_program
from jaxuav.config import load
from jaxuav.evaluation.summary import mean_ci
from jaxuav.policy import Policy
from jaxuav.registry import make_env

EASY = ["total_timesteps=128000", "num_envs=16", "num_steps=100", "env.max_steps=100",
        "env.num_uavs=2", "env.num_obstacles=0", "fc_size=64", "rnn_size=32", "ent_coef=0",
        "weights=conditioned"]
TIME, COVERAGE = [0.9, 0.05, 0.05], [0.05, 0.05, 0.9]


@pytest.mark.slow
@pytest.mark.xla_defaults
def test_changing_the_weights_at_evaluation_changes_behaviour_as_asked():
    config = load(None, EASY)
    state, _ = train_in_one_program(config)
    policy = Policy(config, state.params["actor"], 3)
    env, params = make_env(config), config.env_params()
    key = jax.random.key(9)  # the same 1,000 scenarios at both weights: paired differences
    fast = policy.rollout(env, params, key, 1000, weights=TIME, shielded=False)
    wide = policy.rollout(env, params, key, 1000, weights=COVERAGE, shielded=False)
    assert fast["arrivals"].mean() > 0.9 and wide["arrivals"].mean() > 0.9  # it learned

    def arrival_step(stats):  # mean over UAVs; a UAV that never arrived counts max_steps
        return np.where(stats["arrival_step"] >= 0, stats["arrival_step"],
                        config.env_params().max_steps).mean(-1)

    sooner = mean_ci(arrival_step(fast) - arrival_step(wide))
    more = mean_ci(wide["coverage"] - fast["coverage"])
    assert sooner["ci95"][1] < 0, sooner
    assert more["ci95"][0] > 0, more
