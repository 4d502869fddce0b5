"""Compile once across keys, states, actions and params; vmap equals a Python loop; determinism."""

from __future__ import annotations

import collections

import jax
import jax.numpy as jnp
import numpy as np

from jaxuav.env import AutoResetWrapper


from uav_fixtures import *  # noqa: F401,F403  (the module's fixtures)
from uav_helpers import *  # noqa: F401,F403

# ------------------------------------------------------------------------ compile once, vmap
def test_compiles_once_across_keys_states_actions_and_params(env, params):
    """reset / step / global_state / wrapper step trace exactly once under jit, whatever the
    keys, states (fresh, stepped, hand-built), actions (incl. non-finite) and physical param
    values (speeds, reward weights, wind, dt, episode length, scenario ranges)."""
    counts = collections.Counter()
    wrapper = AutoResetWrapper(env)
    reset = counted_jit(env.reset, counts, "reset")
    step = counted_jit(env.step, counts, "step")
    gstate = counted_jit(env.global_state, counts, "global_state")
    wreset = counted_jit(wrapper.reset, counts, "wrapper.reset")
    wstep = counted_jit(wrapper.step, counts, "wrapper.step")
    variants = [
        params,
        params.replace(max_speed_h=7.5, max_speed_v=2.5, max_accel=6.0),
        params.replace(reward_weights=jnp.array([0.3, 2.0, 5.0])),
        params.replace(wind_std=0.8, wind_mean=jnp.array([0.2, -0.1, 0.0])),
        params.replace(dt=0.25, max_steps=5, collision_distance=3.0, sensing_radius=80.0,
                       arrival_radius=8.0, safe_distance=20.0),
        params.replace(start_x=(5.0, 25.0), obstacle_height=(5.0, 30.0), footprint_cap=10.0,
                       time_cost=0.1, crash_penalty=5.0, geofence_penalty=1.0),
    ]
    rng = np.random.default_rng(0)
    rewards = []
    for i, p in enumerate(variants):
        for j in range(3):
            key = jax.random.PRNGKey(100 * i + j)
            _, s = reset(key, p)
            _, ws = wreset(key, p)
            if j == 2:  # a hand-built state from NumPy arrays
                s = s.replace(pos=jnp.asarray(np.asarray(s.pos) + 1.0, jnp.float32),
                              crashed=jnp.asarray([True, False, False, False]))
            for k in range(6):
                a = rng.uniform(-2, 2, (N, 3)).astype(np.float32)
                if k == 3:
                    a[0, 0], a[1, 2] = np.nan, np.inf
                _, s, r, _, _ = step(jax.random.fold_in(key, k), s, a, p)
                _, ws, _, _, _ = wstep(jax.random.fold_in(key, k), ws, jnp.asarray(a), p)
                gstate(s, p)
                rewards.append(float(r[0]))
    assert dict(counts) == {"reset": 1, "step": 1, "global_state": 1, "wrapper.reset": 1,
                            "wrapper.step": 1}
    assert len(set(rewards)) > 10  # the calls really ran on different data


def test_vmap_equals_python_loop(env, params, J):
    """jit(vmap(reset/step/global_state)) over 16 envs equals 16 single-env calls, all outputs."""
    b, steps = 16, 5
    p = params.replace(wind_std=0.5)  # exercise the key path of step too
    v_reset = jax.jit(jax.vmap(env.reset, (0, None)))
    v_step = jax.jit(jax.vmap(env.step, (0, 0, 0, None)))
    v_gs = jax.jit(jax.vmap(env.global_state, (0, None)))
    keys = jax.random.split(jax.random.PRNGKey(7), b)
    actions = np.asarray(jax.random.uniform(jax.random.PRNGKey(8), (steps, b, N, 3),
                                            minval=-1.5, maxval=1.5))
    step_keys = jax.random.split(jax.random.PRNGKey(9), steps * b).reshape(steps, b, -1)

    v_out = v_reset(keys, p)
    loop_out = [J.reset(keys[i], p) for i in range(b)]
    assert_trees_close(np_tree(v_out), np_tree(jax.tree.map(lambda *x: jnp.stack(x), *loop_out)),
                       rtol=1e-5, atol=1e-5, what="reset")
    v_state = v_out[1]
    loop_states = [o[1] for o in loop_out]
    for t in range(steps):
        v_out = v_step(step_keys[t], v_state, actions[t], p)
        loop_out = [J.step(step_keys[t, i], loop_states[i], actions[t, i], p) for i in range(b)]
        stacked = jax.tree.map(lambda *x: jnp.stack(x), *loop_out)
        assert_trees_close(np_tree(v_out), np_tree(stacked), rtol=1e-5, atol=1e-5,
                           what=f"step {t}")
        v_state, loop_states = v_out[1], [o[1] for o in loop_out]
    v_g = v_gs(v_state, p)
    loop_g = jnp.stack([J.global_state(s, p) for s in loop_states])
    np.testing.assert_allclose(np.asarray(v_g), np.asarray(loop_g), rtol=1e-5, atol=1e-5)


def test_params_can_be_vmapped_for_domain_randomisation(env, params):
    """EnvParams is a pytree: a batch of envs with different speed limits and reward weights runs
    under one vmap, each env obeying its own numbers."""
    b = 4
    batch = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (b,) + jnp.shape(x)), params)
    speeds = jnp.array([3.0, 6.0, 9.0, 12.0])
    batch = batch.replace(max_speed_h=speeds,
                          reward_weights=jnp.array([[1.0, 1, 1], [0, 0, 0], [2, 0, 0], [0, 1, 0]]))
    v_reset = jax.jit(jax.vmap(env.reset))
    v_step = jax.jit(jax.vmap(env.step))
    keys = jax.random.split(jax.random.PRNGKey(3), b)
    _, s = v_reset(keys, batch)
    a = jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0]), (b, N, 3))  # accelerate toward the targets
    for t in range(12):
        _, s, r, _, info = v_step(jax.random.split(jax.random.PRNGKey(t), b), s, a, batch)
    hspeed = np.linalg.norm(np.asarray(s.vel)[..., :2], axis=-1)  # (b, N)
    flying = ~(np.asarray(s.arrived) | np.asarray(s.crashed))
    for i in range(b):
        assert np.all(hspeed[i] <= float(speeds[i]) + TOL)
        np.testing.assert_allclose(hspeed[i][flying[i]], float(speeds[i]), rtol=1e-4)
    comps = np.asarray(info["reward_components"])[:, 0]  # (b, 3)
    np.testing.assert_allclose(np.asarray(r)[:, 0],
                               np.sum(comps * np.asarray(batch.reward_weights), -1), rtol=1e-5,
                               atol=1e-7)
    assert float(r[1, 0]) == 0.0


def test_same_key_same_trajectory(J, params):
    """Reset + 25 steps (with wind, so the step key matters) twice with the same keys: identical."""
    p = params.replace(wind_std=1.0)

    def run():
        obs, s = J.reset(jax.random.PRNGKey(42), p)
        out = [(obs, s)]
        rng = np.random.default_rng(1)
        for t in range(25):
            a = rng.uniform(-1, 1, (N, 3)).astype(np.float32)
            out.append(J.step(jax.random.PRNGKey(1000 + t), s, a, p))
            s = out[-1][1]
        return np_tree(out)

    assert_trees_close(run(), run(), what="trajectory")


def test_different_keys_give_different_layouts(J, params):
    layouts = [np_tree(J.reset(jax.random.PRNGKey(k), params)[1]) for k in range(8)]
    for a in range(len(layouts)):
        for b in range(a):
            for field in ("obstacles", "start", "target"):
                x, y = getattr(layouts[a], field), getattr(layouts[b], field)
                assert np.max(np.abs(x - y)) > 1e-3, f"keys {a} and {b}: same {field}"
