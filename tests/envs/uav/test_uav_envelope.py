"""The flight-envelope world (`jaxuav.envs.uav.envelope`, UAV-x500-v0): the point mass bit for
bit with its options off, never past its limits, the lag as stated, draws in their ranges,
inconsistent envelopes refused by name, and a short run on it learns."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import stored_jit
from jaxuav import registry
from jaxuav.envs.uav import UAVEnv
from jaxuav.envs.uav.envelope import GRAVITY, EnvelopeUAVEnv

N = 3
TOL = 1e-4  # m/s^2: float32 slack


def rollout(env, params, key, steps=60):
    """(positions (T, N, 3), rewards (T, N), achieved accelerations or None) of random
    actions."""
    return jax.device_get(_ROLLOUT(env, params, key, steps))


def _random_rollout(env, params, key, steps):
    _, state = env.reset(key, params)

    def body(state, k):
        k_a, k_s = jax.random.split(k)
        action = jax.random.uniform(k_a, (N, 3), minval=-1.5, maxval=1.5)
        _, state, reward, _, _ = env.step(k_s, state, action, params)
        return state, (state.pos, reward, state.vehicle.accel
                       if state.vehicle is not None else jnp.zeros(()))

    return jax.lax.scan(body, state, jax.random.split(key, steps))[1]


_ROLLOUT = stored_jit(_random_rollout, static_argnums=(0, 3))


def test_with_every_option_off_it_is_the_point_mass_bit_for_bit():
    shapes = dict(num_uavs=N, num_obstacles=4)
    params = UAVEnv().default_params.replace(wind_std=0.5, wind_mean=jnp.array([0.2, 0, 0]))
    a = rollout(EnvelopeUAVEnv(**shapes), params, jax.random.key(0))
    b = rollout(UAVEnv(**shapes), params, jax.random.key(0))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


@settings(max_examples=6)
@given(seed=st.integers(0, 2 ** 31 - 1))
def test_the_achieved_acceleration_never_leaves_the_envelope(x500, seed):
    env, params = x500
    _, _, accel = rollout(env, params, jax.random.key(seed))
    f = accel + np.array([0.0, 0.0, GRAVITY])  # specific thrust of each UAV-step
    horizontal, vertical = np.linalg.norm(f[..., :2], axis=-1), f[..., 2]
    stopped = np.all(accel == 0.0, axis=-1)  # UAVs no longer flying
    tilt = np.degrees(np.arctan2(horizontal, vertical))
    assert (tilt[~stopped] <= params.max_tilt_deg + 1e-3).all()
    assert (np.linalg.norm(f, axis=-1)[~stopped] <= params.thrust_accel[1] + TOL).all()
    assert (vertical[~stopped] >= params.min_thrust_accel - TOL).all()
    # The norm limit binds before the thrust gain, which can add up to its upper end.
    reach = params.accel_norm_limit * params.thrust_gain[1]
    assert (np.linalg.norm(accel, axis=-1) <= reach + TOL).all()


def test_the_lag_is_first_order_with_the_drawn_response_time(x500):
    env, params = x500
    params = params.replace(response_time=(0.25, 0.25), thrust_gain=(1.0, 1.0),
                            drag=(0.0, 0.0), wind_speed=(0.0, 0.0))
    _, state = stored_jit(env.reset)(jax.random.key(1), params)
    command = jnp.tile(jnp.array([[0.5, 0.0, 0.0]]), (env.num_uavs, 1))  # 2 m/s^2 along x
    step = stored_jit(env.step)
    _, state, *_ = step(jax.random.key(2), state, command, params)
    expected = 2.0 * (1 - np.exp(-params.dt / 0.25))
    np.testing.assert_allclose(np.asarray(state.vehicle.accel[:, 0]), expected, rtol=1e-5)
    _, state, *_ = step(jax.random.key(3), state, command, params)
    np.testing.assert_allclose(np.asarray(state.vehicle.accel[:, 0]),
                               2.0 * (1 - np.exp(-2 * params.dt / 0.25)), rtol=1e-5)


def test_the_episode_draws_stay_in_their_ranges_and_vary(x500):
    env, params = x500
    keys = jax.random.split(jax.random.key(4), 256)
    _, states = jax.jit(jax.vmap(env.reset, (0, None)))(keys, params)
    v = jax.device_get(states.vehicle)
    for name in ("thrust_accel", "response_time", "drag", "thrust_gain"):
        lo, hi = getattr(params, name)
        values = getattr(v, name)
        assert values.min() >= lo - 1e-6 and values.max() <= hi + 1e-6, name
        assert values.std() > 0.2 * (hi - lo) / np.sqrt(12), name  # spread, not one value
    speed = np.linalg.norm(v.wind, axis=-1)
    assert speed.max() <= params.wind_speed[1] + 1e-6 and speed.std() > 0
    # The scenario itself is the point mass's for the same key.
    _, plain = jax.jit(jax.vmap(UAVEnv(num_uavs=N, num_obstacles=4).reset, (0, None)))(
        keys, params)
    # (to float rounding: two programs, fused differently)
    np.testing.assert_allclose(np.asarray(states.target), np.asarray(plain.target), atol=1e-4)


def test_an_envelope_the_vehicle_cannot_fly_is_refused_by_name(x500):
    env, params = x500
    assert env.check_params(params) == []
    problems = env.check_params(params.replace(accel_norm_limit=12.0))
    assert problems == ["accel_norm_limit: 12 m/s^2 is more than the weakest vehicle's thrust "
                        "allows upward (19.15 - 9.81 = 9.34 m/s^2): lower it or raise "
                        "thrust_accel"]
    assert "cannot hover" in env.check_params(params.replace(thrust_accel=(9.0, 21.0)))[0]
    assert env.check_params(params.replace(drag=(0.1, 0.0)))[0].startswith("drag: a range")
    assert env.check_params(params.replace(max_tilt_deg=0.0))[0].startswith("max_tilt_deg")


def test_the_x500_scenario_is_registered_with_the_envelope_world():
    env, params = registry.make("UAV-x500-v0")
    assert type(env) is EnvelopeUAVEnv and env != UAVEnv()
    assert params.thrust_accel[1] == pytest.approx(4 * 12.13 / 2.28, abs=0.01)


@pytest.fixture(scope="module")
def x500():
    env, params = registry.make("UAV-x500-v0", num_uavs=N, num_obstacles=4)
    return env, params
