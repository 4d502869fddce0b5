"""The safety filter: hand-built dangers are turned away in time, a UAV far from everything is
left alone, random actions crash less through it, and bad input stays finite or is refused."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import CONFIGS, stored_jit
from jaxuav.baselines import random_policy
from jaxuav.config import ConfigError, load
from jaxuav.envs.uav import UAVEnv
from jaxuav.evaluation import rollout_stats
from jaxuav.envs.uav.safety import ShieldParams, Shielded, safety_filter

ENV = UAVEnv(num_uavs=2, num_obstacles=1, grid_size=10)
PARAMS = ENV.default_params.replace(max_steps=150)
FAR = jnp.array([[195.0, 5.0, 1.0, 1.0]])  # a tiny obstacle in a far corner: out of sight


def scene(pos, vel, obstacles=FAR, target=((190.0, 100.0, 20.0), (190.0, 120.0, 20.0))):
    """A UAVEnv state of two UAVs at pos (2, 3) m with vel (2, 3) m/s."""
    _, state = _RESET(jax.random.key(0), PARAMS)
    return state.replace(pos=jnp.asarray(pos, jnp.float32), vel=jnp.asarray(vel, jnp.float32),
                         target=jnp.asarray(target, jnp.float32),
                         obstacles=jnp.asarray(obstacles, jnp.float32))


_RESET = stored_jit(ENV.reset)
_OBSERVE = stored_jit(ENV.observe)
_FILTER = stored_jit(lambda obs, action: safety_filter(obs, action, PARAMS, ShieldParams(),
                                                       ENV.obs_layout))


def fly(env, state, action, steps=120):
    """Hold `action` (2, 3) for `steps` steps; returns which UAVs crashed (2,)."""
    obs = ENV.observe(state, PARAMS)
    if isinstance(env, Shielded):
        state = env.reset(jax.random.key(0), PARAMS)[1].replace(env_state=state, obs=obs)

    def body(state, k):
        _, state, _, _, info = env.step(k, state, action, PARAMS)
        return state, info["crashed"]

    state, crashed = jax.lax.scan(body, state, jax.random.split(jax.random.key(1), steps))
    return crashed[-1]


# Each case: UAV 0 (and UAV 1 head-on or behind it) driven at full acceleration into the
# danger.
CASES = {
    "wall": ([[20.0, 100.0, 20.0], [20.0, 20.0, 20.0]], [[12.0, 0, 0], [0, 0, 0]],
             [[150.0, 100.0, 60.0, 59.0]], [[1.0, 0, 0], [0, 0, 0]]),
    "cylinder": ([[40.0, 100.0, 20.0], [20.0, 20.0, 20.0]], [[12.0, 0, 0], [0, 0, 0]],
                 [[100.0, 100.0, 10.0, 59.0]], [[1.0, 0, 0], [0, 0, 0]]),
    "head-on": ([[60.0, 100.0, 20.0], [140.0, 100.0, 20.0]], [[12.0, 0, 0], [-12.0, 0, 0]],
                FAR, [[1.0, 0, 0], [-1.0, 0, 0]]),
    "dive": ([[100.0, 100.0, 40.0], [20.0, 20.0, 20.0]], [[0, 0, -4.0], [0, 0, 0]],
             FAR, [[0, 0, -1.0], [0, 0, 0]]),
    # Two UAVs 6 m apart at full speed toward a side wall: the geofence stops the leader there
    # dead, in one step, and a follower that counted on its velocity flies into it.
    "convoy to a wall": ([[30.0, 100.0, 20.0], [36.0, 100.0, 20.0]],
                         [[-12.0, 0, 0], [-12.0, 0, 0]], FAR, [[-1.0, 0, 0], [-1.0, 0, 0]]),
}


FLY_PLAIN = stored_jit(lambda s, a: fly(ENV, s, a))
FLY_SHIELDED = stored_jit(lambda s, a: fly(Shielded(ENV), s, a))


@pytest.mark.parametrize("case", CASES)
def test_a_uav_driven_at_a_danger_is_turned_away_in_time(case):
    pos, vel, obstacles, action = CASES[case]
    state, action = scene(pos, vel, obstacles), jnp.asarray(action, jnp.float32)
    assert bool(FLY_PLAIN(state, action)[0])  # unfiltered, UAV 0 crashes
    assert not np.any(np.asarray(FLY_SHIELDED(state, action))), case  # filtered, nobody does


def test_a_uav_far_from_everything_is_not_touched():
    state = scene([[100.0, 100.0, 30.0], [60.0, 40.0, 30.0]], [[3.0, 1.0, 0.5], [0, 2.0, 0]])
    obs = _OBSERVE(state, PARAMS)
    for k in range(5):
        action = jax.random.uniform(jax.random.key(k), (2, 3), minval=-1, maxval=1)
        safe, info = _FILTER(obs, action)
        np.testing.assert_array_equal(np.asarray(safe), np.asarray(action))
        assert not np.any(np.asarray(info["intervened"]))


def test_random_actions_crash_less_through_the_filter_and_stay_inside_the_invariants():
    env = UAVEnv()  # the default scenario: 4 UAVs, 8 obstacles
    params = env.default_params
    plain = rollout_stats(env, random_policy(3), jax.random.key(3), 128, params)
    safe = rollout_stats(Shielded(env), random_policy(3), jax.random.key(3), 128, params)
    assert plain["crashes"].mean() > 0.5  # random actions mostly crash ...
    assert safe["crashes"].mean() <= 0.02  # ... and through the filter hardly ever
    for name in ("crash_ground", "crash_obstacle", "crash_uav"):
        assert safe[name].sum() <= plain[name].sum(), name
    assert np.all(np.isfinite(safe["return"])) and np.all(safe["path_length"] >= 0)
    assert np.all(safe["min_separation"] > 0)
    rate = safe["shield_steps"].sum() / safe["flying_steps"].sum()
    assert 0 < rate < 1


def test_non_finite_actions_and_empty_surroundings_stay_finite():
    state = scene([[100.0, 100.0, 30.0], [20.0, 20.0, 20.0]], [[0, 0, 0], [0, 0, 0]])
    obs = _OBSERVE(state, PARAMS)
    bad = jnp.array([[jnp.nan, jnp.inf, -jnp.inf], [jnp.nan, 0.0, 1e9]])
    safe, info = _FILTER(obs, bad)
    assert np.all(np.isfinite(np.asarray(safe))) and np.all(np.abs(np.asarray(safe)) <= 1)
    assert np.all(np.isfinite(np.asarray(info["change"])))
    no_slots = UAVEnv(num_uavs=1, num_obstacles=0, num_neighbours=0,
                      num_obstacles_observed=0, num_rays=0)
    obs, _ = stored_jit(no_slots.reset)(jax.random.key(0), no_slots.default_params)
    safe, _ = stored_jit(lambda obs, action: safety_filter(
        obs, action, no_slots.default_params, ShieldParams(), no_slots.obs_layout),
        name=repr(no_slots))(obs, jnp.full((1, 3), jnp.nan))
    assert np.all(np.isfinite(np.asarray(safe)))


def test_a_filter_inconsistent_with_the_env_is_refused_by_key():
    with pytest.raises(ConfigError) as err:
        load(CONFIGS / "smoke.toml", ["shield=eval", "shield_braking=1.5",
                                      "shield_obstacle_margin=-1"])
    text = str(err.value)
    assert "shield_braking" in text and "env.max_accel" in text
    assert "shield_obstacle_margin: must be >= 0" in text
