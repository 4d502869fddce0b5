"""Wind, and random valid states under arbitrary actions."""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp



from uav_fixtures import *  # noqa: F401,F403  (the module's fixtures)
from uav_helpers import *  # noqa: F401,F403

# ----------------------------------------------------------------------------------- wind
def test_wind_makes_steps_depend_on_the_key(J, scene, params):
    s = scene()
    windy = params.replace(wind_std=2.0)
    a = do_step(J, s, windy, key=1)
    b = do_step(J, s, windy, key=2)
    a2 = do_step(J, s, windy, key=1)
    assert np.abs(a.s.pos - b.s.pos).max() > 1e-3
    assert_trees_close(a.s, a2.s, what="same key")
    # Over a rollout: different key sequences, different trajectories.
    def run(seed, p):
        st_ = s
        for t in range(10):
            st_ = J.step(jax.random.PRNGKey(seed * 100 + t), st_, jnp.zeros((N, 3)), p)[1]
        return np.asarray(st_.pos)
    assert np.abs(run(1, windy) - run(2, windy)).max() > 0.1


def test_no_wind_steps_do_not_depend_on_the_key(J, scene, params):
    s = scene(vel={0: [3, 1, 0]})
    for p in (params, params.replace(wind_mean=jnp.array([0.4, -0.2, 0.1]))):
        a = do_step(J, s, p, key=1, action=np.full((N, 3), 0.3))
        b = do_step(J, s, p, key=2, action=np.full((N, 3), 0.3))
        assert_trees_close(a.s, b.s, what="state")
        np.testing.assert_array_equal(a.obs, b.obs)
        np.testing.assert_array_equal(a.reward, b.reward)
    # A steady wind accelerates a hovering UAV by wind_mean: v' = w dt, p' = p + w dt^2.
    w = np.array([0.4, -0.2, 0.1])
    out = do_step(J, scene(), params.replace(wind_mean=jnp.asarray(w, jnp.float32)))
    np.testing.assert_allclose(out.s.vel[0], w * 0.5, rtol=1e-5)
    np.testing.assert_allclose(out.s.pos[0], DEFAULT_POS[0] + w * 0.25, rtol=1e-6)


@given(pos=hnp.arrays(np.float32, (N, 3), elements=st.floats(0.0, 1.0, width=32)),
       vel=hnp.arrays(np.float32, (N, 3), elements=st.floats(-1.0, 1.0, width=32)),
       status=hnp.arrays(np.int8, (N,), elements=st.integers(0, 2)),
       action=hnp.arrays(np.float32, (N, 3),
                         elements=st.floats(width=32, allow_nan=True, allow_infinity=True)))
@settings(max_examples=60)
def test_random_valid_states_and_arbitrary_actions_keep_the_constraints(
        J, base_state, params, pos, vel, status, action):
    size, ceiling = float(params.arena_size), float(params.ceiling)
    s = base_state.replace(
        pos=jnp.asarray(pos * np.array([size, size, ceiling], np.float32)),
        vel=jnp.asarray(vel * np.array([8.0, 8.0, 4.0], np.float32)),  # within the limits
        arrived=jnp.asarray(status == 1), crashed=jnp.asarray(status == 2))
    out = do_step(J, s, params, action)
    p, v = out.s.pos, out.s.vel
    assert np.isfinite(p).all() and np.isfinite(v).all() and np.isfinite(out.obs).all()
    assert np.isfinite(out.reward).all()
    assert (p >= 0).all() and (p[:, :2] <= size).all() and (p[:, 2] <= ceiling).all()
    assert (np.hypot(v[:, 0], v[:, 1]) <= float(params.max_speed_h) + 1e-3).all()
    assert (np.abs(v[:, 2]) <= float(params.max_speed_v) + 1e-3).all()
    stopped = status > 0
    np.testing.assert_array_equal(p[stopped], np.asarray(s.pos)[stopped])  # stay put
    assert (v[stopped] == 0).all()
    assert (out.s.arrived | ~np.asarray(s.arrived)).all()  # absorbing
    assert (out.s.crashed | ~np.asarray(s.crashed)).all()
    assert (out.info["action_nonfinite"] == (~np.isfinite(action)).sum(-1)).all()
