"""Fixtures of the UAV world's tests: one env, its params, its functions jitted once per
module (through the program store), and hand-made scenes."""

from __future__ import annotations

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuav.env import AutoResetWrapper

from jaxuav.envs.uav import UAVEnv

from conftest import stored_jit
from uav_helpers import N  # noqa: F401

# ----------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def env():
    return UAVEnv(num_uavs=N)


@pytest.fixture(scope="module")
def params(env):
    return env.default_params


@pytest.fixture(scope="module")
def J(env):
    """The single-env functions, jitted once for the module through the program store (a later
    run of the suite reads them back instead of tracing them); `J.step.keys` holds the keys
    it was called with, a new one wherever jax.jit would trace again."""
    wrapper = AutoResetWrapper(env)
    return SimpleNamespace(
        env=env,
        wrapper=wrapper,
        reset=stored_jit(env.reset),
        step=stored_jit(env.step),
        observe=stored_jit(env.observe),
        global_state=stored_jit(env.global_state),
        wreset=stored_jit(wrapper.reset),
        wstep=stored_jit(wrapper.step),
    )


@pytest.fixture(scope="module")
def base_state(J, params):
    return J.reset(jax.random.PRNGKey(0), params)[1]


# Far apart (> sensing radius), mid-altitude, away from walls and parked obstacles.
DEFAULT_POS = np.array([[40.0, 40.0, 30.0], [40.0, 160.0, 30.0], [160.0, 40.0, 30.0],
                        [160.0, 160.0, 30.0]])
PARKED_OBSTACLE = np.array([5.0, 195.0, 1.0, 1.0])  # tiny cylinder in a corner nobody visits


def _override(array, value):
    if value is None:
        return array
    if isinstance(value, dict):
        for i, v in value.items():
            array[i] = v
    else:
        array[...] = value
    return array


@pytest.fixture(scope="module")
def scene(base_state, env):
    """Build a hand-made state from a reset state: by default 4 hovering UAVs far apart, all
    obstacles parked in a corner, the whole grid already covered (no coverage reward), t = 0.
    Per-UAV fields accept a full array or a dict {uav index: value}."""
    g, m = env.grid_size, env.num_obstacles

    def make(pos=None, vel=None, target=None, obstacles=None, covered=True, arrived=None,
             crashed=None, t=0):
        p = _override(DEFAULT_POS.copy(), pos)
        v = _override(np.zeros((N, 3)), vel)
        tgt = p + np.where(p[:, 1:2] < 100.0, 1.0, -1.0) * np.array([0.0, 40.0, 0.0])
        tgt = _override(tgt, target)
        obst = _override(np.tile(PARKED_OBSTACLE, (m, 1)), obstacles)
        cov = np.full((g, g), covered, bool) if np.ndim(covered) == 0 else np.asarray(covered)
        arr = _override(np.zeros(N, bool), arrived)
        cra = _override(np.zeros(N, bool), crashed)
        return base_state.replace(
            pos=jnp.asarray(p, jnp.float32), vel=jnp.asarray(v, jnp.float32),
            target=jnp.asarray(tgt, jnp.float32), start=jnp.asarray(p, jnp.float32),
            obstacles=jnp.asarray(obst, jnp.float32), covered=jnp.asarray(cov, bool),
            arrived=jnp.asarray(arr, bool), crashed=jnp.asarray(cra, bool),
            t=jnp.asarray(t, jnp.int32))

    return make

