"""A short run on an easy scenario (2 UAVs, no obstacles) learns: it ends far above a random
policy's success and return; so does one with the safety filter in the loop. About a minute
each on 2 CPU cores."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import train_in_one_program
from jaxuav.config import load
from jaxuav.env import AutoResetWrapper
from jaxuav.registry import make_env

EASY = ["total_timesteps=128000", "num_envs=16", "num_steps=100", "env.max_steps=100",
        "env.num_uavs=2", "env.num_obstacles=0", "fc_size=64", "rnn_size=32", "ent_coef=0"]


def random_policy_stats(config, num_envs=64):
    """Mean return and success of uniform random actions over one episode per env."""
    env = AutoResetWrapper(make_env(config))
    params = config.env_params()

    @jax.jit
    def run(key):
        _, state = jax.vmap(env.reset, (0, None))(jax.random.split(key, num_envs), params)

        def body(carry, k):
            state, ret, done_once, success = carry
            k_a, k_s = jax.random.split(k)
            act = jax.random.uniform(k_a, (num_envs, make_env(config).num_agents, 3), minval=-1,
                                     maxval=1)
            _, state, _, _, info = jax.vmap(env.step, (0, 0, 0, None))(
                jax.random.split(k_s, num_envs), state, act, params)
            first = info["episode_done"] & ~done_once
            ret = jnp.where(first, info["episode"]["return"], ret)
            success = jnp.where(first, info["episode"]["arrivals"], success)
            return (state, ret, done_once | info["episode_done"], success), None

        init = (state, jnp.zeros(num_envs), jnp.zeros(num_envs, bool), jnp.zeros(num_envs))
        (_, ret, _, success), _ = jax.lax.scan(body, init, jax.random.split(key, 100))
        return ret.mean(), success.mean()

    return [float(x) for x in run(jax.random.key(123))]


@pytest.mark.slow
@pytest.mark.xla_defaults
def test_short_run_learns_to_reach_targets():
    config = load(None, EASY)
    _, metrics = train_in_one_program(config)
    success = np.asarray(metrics["success_rate"])
    returns = np.asarray(metrics["return"])
    random_return, random_success = random_policy_stats(config)
    final_success, final_return = success[-5:].mean(), returns[-5:].mean()
    assert random_success < 0.1
    assert final_success > 0.6, f"final success {final_success:.2f}"
    assert final_return > random_return + 1.0, (final_return, random_return)
    assert final_success > success[:5].mean() + 0.5


@pytest.mark.slow
@pytest.mark.xla_defaults
def test_short_run_with_the_safety_filter_in_training_learns():
    config = load(None, EASY + ["shield=train"])
    _, metrics = train_in_one_program(config)
    success, crashes = np.asarray(metrics["success_rate"]), np.asarray(metrics["crash_rate"])
    assert success[-5:].mean() > 0.6, success[-5:]
    assert crashes.max() < 0.05  # the filter keeps even the untrained policy from crashing
    assert float(np.asarray(metrics["shield_rate"]).max()) > 0  # and it did act


@pytest.mark.slow
@pytest.mark.xla_defaults
def test_short_run_on_the_x500_envelope_learns():
    """Lag, thrust and tilt limits, drag, gain and wind drawn per episode: still learnable."""
    config = load(None, ["env.id=UAV-x500-v0"] + EASY)
    _, metrics = train_in_one_program(config)
    success = np.asarray(metrics["success_rate"])
    assert success[-5:].mean() > 0.6, success[-5:]
    assert success[-5:].mean() > success[:5].mean() + 0.5
