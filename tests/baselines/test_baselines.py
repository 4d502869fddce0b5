"""The reference controller, the random policy, the evaluation helpers and the demo."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuav.baselines import random_action, reference_action, reference_policy
from jaxuav.envs.uav.obs_layout import decode_obs
from jaxuav.evaluation import rollout_stats
from jaxuav.envs.uav import UAVEnv

NUM_EPISODES = 64


@pytest.fixture(scope="module")
def env4():
    env = UAVEnv(num_uavs=4)
    return env, env.default_params


@pytest.fixture(scope="module")
def reference_stats(env4):
    env, params = env4
    return rollout_stats(env, reference_policy(env, params), jax.random.key(0), NUM_EPISODES,
                         params)


@pytest.fixture(scope="module")
def random_stats(env4):
    env, params = env4
    return rollout_stats(env, random_action, jax.random.key(0), NUM_EPISODES, params)


def test_reference_beats_random(reference_stats, random_stats):
    ref, rnd = reference_stats, random_stats
    assert ref["arrivals"].mean() > 0.9
    assert ref["crashes"].mean() < 0.05
    assert rnd["arrivals"].mean() < 0.1
    assert ref["success"].mean() > rnd["success"].mean() + 0.7
    assert ref["return"].mean() > rnd["return"].mean() + 3.0


def test_rollout_stats_are_consistent(env4, reference_stats, random_stats):
    env, params = env4
    for s in (reference_stats, random_stats):
        assert all(len(v) == NUM_EPISODES for v in s.values())
        assert np.all((s["length"] >= 1) & (s["length"] <= params.max_steps))
        assert np.all(s["arrivals"] + s["crashes"] <= 1.0 + 1e-6)
        np.testing.assert_array_equal(s["success"], s["arrivals"] == 1.0)
        np.testing.assert_allclose((s["crash_ground"] + s["crash_obstacle"] + s["crash_uav"]), s["crashes"] * env.num_uavs,
                                   atol=1e-5)
        np.testing.assert_allclose(s["components"].sum(-1), s["return"], rtol=1e-4, atol=1e-4)
        assert np.all((s["coverage"] > 0) & (s["coverage"] <= 1))


def test_recurrent_form_gets_done_and_its_carry(env4, reference_stats):
    """The carry starts at init_carry, done is True on the first observation, and the carry
    comes back: a policy that dives into the ground unless its step counter was reset there
    flies like the reference controller."""
    env, params = env4
    ref = reference_policy(env, params)

    def counting(key, obs, carry, done):
        carry = jnp.where(done, 0, carry + 1)
        dive = jnp.array([0.0, 0.0, -1.0])
        action = jnp.where((carry >= 0)[:, None], ref(key, obs), dive)
        return action, carry

    stats = rollout_stats(env, counting, jax.random.key(0), NUM_EPISODES, params,
                          init_carry=jnp.full(env.num_uavs, -10))
    assert stats["crash_ground"].sum() == reference_stats["crash_ground"].sum() == 0
    assert abs(stats["arrivals"].mean() - reference_stats["arrivals"].mean()) < 0.05


def test_decode_obs_recovers_the_state(env4):
    env, params = env4
    obs, state = jax.jit(env.reset)(jax.random.key(3), params)
    # UAV 0 flies over obstacle 0, inside its footprint, where the surface vector flips.
    ox, oy, _, height = state.obstacles[0]
    pos = state.pos.at[0].set(jnp.stack([ox + 3.0, oy - 2.0, jnp.minimum(height, 50.0) + 5.0]))
    state = state.replace(pos=pos, vel=state.vel.at[1].set(jnp.array([3.0, -2.0, 1.0])))
    obs = jax.jit(env.observe)(state, params)
    o = decode_obs(obs, params, env.obs_layout)
    np.testing.assert_allclose(o.pos, state.pos, atol=1e-4)
    np.testing.assert_allclose(o.to_target, state.target - state.pos, atol=1e-4)
    np.testing.assert_allclose(o.vel, state.vel, atol=1e-5)
    # Each visible obstacle slot locates a real cylinder: centre, radius and height.
    centre = state.pos[:, None, :2] + o.ob_centre
    top = state.pos[:, None, 2] + o.ob_above
    found = jnp.concatenate([centre, o.ob_radius[..., None], top[..., None]], -1)  # (N, L, 4)
    err = jnp.min(jnp.max(jnp.abs(found[:, :, None] - state.obstacles[None, None]), -1), -1)
    assert bool(o.ob_visible[0, 0]) and float(o.ob_surface[0, 0]) < 0
    assert float(jnp.max(jnp.where(o.ob_visible, err, 0.0))) < 1e-2


def test_reference_actions_finite_and_bounded(env4):
    """On real observations and on garbage (noise, zeros, impossible speeds) alike."""
    env, params = env4
    obs, _ = jax.jit(env.reset)(jax.random.key(1), params)
    noise = jax.random.normal(jax.random.key(2), (256, env.obs_size)) * 3.0
    batch = jnp.concatenate([obs, noise, jnp.zeros((8, env.obs_size)), obs.at[:, 3:6].set(5.0)])
    a = np.asarray(jax.jit(lambda o: reference_action(o, params))(batch))
    assert a.shape == (batch.shape[0], 3)
    assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)
    r = np.asarray(random_action(jax.random.key(0), obs))
    assert r.shape == (env.num_uavs, 3) and np.all(np.abs(r) <= 1.0)


def test_demo_writes_png(tmp_path, capsys):
    from jaxuav import demo

    out = tmp_path / "demo.png"
    summary = demo.run(num_uavs=2, seed=0, out=str(out))
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "arrived" in summary and "coverage" in summary
