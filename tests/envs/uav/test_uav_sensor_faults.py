"""Sensors that fail: with every fault off the observation is exactly the fault-free one; noise
and dropout have the stated statistics; dropped entries are zero and flagged; the delayed
observation is the one sensed k steps before; bad values are refused by key."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from jaxuav import registry
from jaxuav.config import ConfigError, load
from jaxuav.envs.uav import UAVEnv
from jaxuav.envs.uav.obs_layout import decode_obs

from conftest import CONFIGS, stored_jit

PLAIN = UAVEnv()
FAULTY = UAVEnv(sensor_faults=True, max_delay=3)
PARAMS = PLAIN.default_params
EPISODES, STEPS = 8, 40


def _rollout(env, params):
    """(obs (E, T + 1, N, O), positions (E, T + 1, N, 3)) of E episodes flown with a fixed
    action sequence (so the motion never depends on the observations)."""
    def episode(key):
        obs, state = env.reset(key, params)

        def body(state, t):
            action = jnp.stack([jnp.cos(0.1 * t), jnp.sin(0.07 * t), 0.2 * jnp.cos(0.05 * t)])
            obs, state, _, _, _ = env.step(jax.random.fold_in(key, t), state,
                                           jnp.broadcast_to(action, (env.num_uavs, 3)), params)
            return state, (obs, state.pos)

        _, (obs_t, pos_t) = jax.lax.scan(body, state, jnp.arange(STEPS))
        return (jnp.concatenate([obs[None], obs_t]),
                jnp.concatenate([state.pos[None], pos_t]))

    return jax.vmap(episode)(jax.random.split(jax.random.key(7), EPISODES))


# Through the program store, named by the env the lambda flies (both share one place).
ROLL = {env: stored_jit(lambda p, env=env: _rollout(env, p), name=repr(env))
        for env in (PLAIN, FAULTY)}


def _without_flags(obs):
    """A FAULTY observation with its missing flags left out: FAULTY's layout minus them is
    PLAIN's."""
    lay = FAULTY.obs_layout
    b = lay.decode(obs)
    nb = lay.neighbour_fields(b.neighbours)
    ob = lay.obstacle_fields(b.obstacles)
    plain = PLAIN.obs_layout
    return plain.encode(b._replace(
        neighbours=plain.encode_slots(nb._replace(missing=nb.missing[..., :0])),
        obstacles=plain.encode_slots(ob._replace(missing=ob.missing[..., :0])),
        ray_missing=b.ray_missing[..., :0]))


@pytest.mark.xla_defaults  # bit for bit under the product's flags (the tests' differ by 1 ulp)
def test_with_every_fault_off_the_observation_is_exactly_the_fault_free_one():
    obs_plain, pos_plain = ROLL[PLAIN](PARAMS)
    obs_faulty, pos_faulty = ROLL[FAULTY](PARAMS)
    assert np.array_equal(np.asarray(pos_plain), np.asarray(pos_faulty))
    assert np.array_equal(np.asarray(_without_flags(obs_faulty)), np.asarray(obs_plain))
    lay = FAULTY.obs_layout
    b = lay.decode(np.asarray(obs_faulty))
    assert not b.ray_missing.any()
    assert not lay.neighbour_fields(b.neighbours).missing.any()
    assert not lay.obstacle_fields(b.obstacles).missing.any()


@settings(max_examples=4)
@given(std=st.floats(0.2, 5.0), p=st.floats(0.05, 0.95))
def test_noise_and_dropout_have_the_stated_statistics(std, p):
    params = PARAMS.replace(noise_own_pos=std, noise_own_vel=0.5 * std, dropout_neighbour=p,
                            dropout_obstacle=p, dropout_ray=p)
    obs, pos = ROLL[FAULTY](params)
    o = decode_obs(obs, params, FAULTY.obs_layout)
    clean = decode_obs(ROLL[FAULTY](PARAMS)[0], PARAMS, FAULTY.obs_layout)
    err = np.asarray(o.pos - pos).reshape(-1)  # position error, m
    n = err.size  # E (T + 1) N 3 = 3,936 draws
    assert abs(err.mean()) < 4 * std / np.sqrt(n)
    assert abs(err.std() / std - 1) < 4 / np.sqrt(2 * n)
    vel_err = np.asarray(o.vel - clean.vel).reshape(-1)
    assert abs(vel_err.std() / (0.5 * std) - 1) < 4 / np.sqrt(2 * vel_err.size)
    for missing in (o.nb_missing, o.ob_missing, o.ray_missing):
        rate, trials = float(np.mean(missing)), missing.size
        assert abs(rate - p) < 4 * np.sqrt(p * (1 - p) / trials), (rate, p)
    # The observation's other entries are untouched: obstacle slots kept match the clean ones.
    kept = ~np.asarray(o.ob_missing)
    np.testing.assert_allclose(np.asarray(o.ob_surface)[kept], np.asarray(clean.ob_surface)[kept],
                               atol=1e-5)


def test_dropped_entries_are_zero_and_flagged():
    params = PARAMS.replace(dropout_neighbour=0.5, dropout_obstacle=0.5, dropout_ray=0.5,
                            noise_ray=1.0)
    obs, _ = ROLL[FAULTY](params)
    lay = FAULTY.obs_layout
    b = lay.decode(np.asarray(obs))
    for fields in (lay.neighbour_fields(b.neighbours), lay.obstacle_fields(b.obstacles)):
        dropped = fields.missing[..., 0] == 1.0
        assert dropped.any() and (~dropped).any()
        for name, x in fields._asdict().items():
            if name != "missing":
                assert np.all(x[dropped] == 0.0), name
        assert set(np.unique(fields.missing)) <= {0.0, 1.0}
    dropped_ray = b.ray_missing == 1.0
    assert dropped_ray.any() and np.all(b.rays[dropped_ray] == 0.0)
    # A visible slot is never flagged: a missing one reads as not visible.
    nb = lay.neighbour_fields(b.neighbours)
    assert not np.any((nb.visible == 1.0) & (nb.missing[..., 0] == 1.0))


def test_the_same_state_gives_the_same_faulty_observation():
    """The faults are drawn from the episode's key and the step: the critic's global state and
    the filter see what the actors saw."""
    env, params = registry.make("UAV-noisy-v0")
    reset, observe = stored_jit(env.reset), stored_jit(env.observe)
    obs, state = reset(jax.random.key(0), params)
    np.testing.assert_array_equal(observe(state, params), obs)
    joint = stored_jit(env.global_state)(state, params)[0, :env.obs_size]
    np.testing.assert_array_equal(joint, obs[0])
    _, other = reset(jax.random.key(1), params)
    assert not np.array_equal(observe(other.replace(pos=state.pos, vel=state.vel,
                                                         obstacles=state.obstacles,
                                                         target=state.target), params), obs)


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_the_delayed_observation_is_the_one_sensed_k_steps_before(delay):
    params = PARAMS.replace(noise_own_pos=1.0, dropout_ray=0.3)
    now, _ = ROLL[FAULTY](params)
    late, _ = ROLL[FAULTY](params.replace(obs_delay=delay))
    now, late = np.asarray(now), np.asarray(late)
    np.testing.assert_array_equal(late[:, delay:], now[:, :STEPS + 1 - delay])
    for t in range(delay):  # before k steps have passed: the first observation
        np.testing.assert_array_equal(late[:, t], now[:, 0])


@pytest.mark.parametrize("key, value, message", [
    ("dropout_ray", 1.5, "a probability must be in [0, 1]"),
    ("dropout_neighbour", -0.1, "a probability must be in [0, 1]"),
    ("noise_own_pos", -1.0, "a standard deviation must be >= 0"),
    ("obs_delay", 4, "at most max_delay = 3"),
])
def test_bad_fault_values_are_refused_by_key(key, value, message):
    problems = FAULTY.check_params(PARAMS.replace(**{key: value}))
    assert any(p.startswith(f"{key}:") and message in p for p in problems), problems


def test_bad_world_values_are_refused_by_key_before_anything_compiles():
    with pytest.raises(ConfigError) as err:
        load(CONFIGS / "smoke.toml", ["env.id=UAV-dynamic-noisy-v0", "env.intruder_speed=[-1, 3]",
                                      "env.obs_delay=40", "env.noise_ray=-2"])
    text = str(err.value)
    assert "env.intruder_speed: a range (low, high) with 0 <= low <= high" in text
    assert "env.obs_delay: 40 steps is not shorter than the episode (max_steps = 40)" in text \
        or "env.obs_delay: 40 steps; this env holds at most max_delay = 2" in text
    assert "env.noise_ray: a standard deviation must be >= 0" in text
    with pytest.raises(ConfigError, match="env.num_intruders: must be an integer >= 0"):
        load(CONFIGS / "smoke.toml", ["env.id=UAV-dynamic-v0", "env.num_intruders=-2"])
    with pytest.raises(ConfigError, match="sensor faults need the env built with sensor_faults"):
        load(CONFIGS / "smoke.toml", ["env.dropout_obstacle=0.2"])
    # The delay must also be shorter than the episode.
    env = UAVEnv(max_delay=50)
    assert any("not shorter than the episode" in p
               for p in env.check_params(env.default_params.replace(obs_delay=50,
                                                                    max_steps=50)))


def test_the_filter_ignores_dropped_rays():
    """A dropped ray reads 0 m; the filter must not take it for a wall at the UAV's side."""
    from jaxuav.envs.uav.safety import ShieldParams, safety_filter

    env = UAVEnv(num_uavs=2, num_obstacles=0, sensor_faults=True)
    params = env.default_params.replace(dropout_ray=1.0)
    _, state = stored_jit(env.reset)(jax.random.key(0), params)
    state = state.replace(pos=jnp.array([[100.0, 60.0, 30.0], [100.0, 140.0, 30.0]]))
    obs = stored_jit(env.observe)(state, params)
    assert np.all(np.asarray(env.obs_layout.decode(obs).ray_missing) == 1.0)
    action = jnp.array([[0.5, 0.0, 0.0], [0.0, -0.3, 0.1]])
    safe, info = stored_jit(lambda o, a, p: safety_filter(o, a, p, ShieldParams(),
                                                          env.obs_layout),
                            name=repr(env))(obs, action, params)
    assert not np.any(np.asarray(info["intervened"]))
    np.testing.assert_array_equal(np.asarray(safe), np.asarray(action))
