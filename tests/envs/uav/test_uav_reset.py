"""Reset scenarios over many keys, base coverage, params and constructor checks."""

from __future__ import annotations

from types import SimpleNamespace

import jax
import numpy as np
import pytest


from jaxuav.envs.uav import UAVEnv

from uav_fixtures import *  # noqa: F401,F403  (the module's fixtures)
from uav_helpers import *  # noqa: F401,F403

# --------------------------------------------------------------------------- reset scenarios
@pytest.fixture(scope="module", params=[4, 8])
def reset_batch(request):
    env = UAVEnv(num_uavs=request.param)
    p = env.default_params
    keys = jax.random.split(jax.random.PRNGKey(123), 2000)
    obs, s = jax.jit(jax.vmap(env.reset, (0, None)))(keys, p)
    return SimpleNamespace(env=env, p=p, obs=np.asarray(obs), s=np_tree(s))


def test_reset_scenarios_valid(reset_batch):
    env, p, s = reset_batch.env, reset_batch.p, reset_batch.s
    b, n = s.pos.shape[:2]
    assert env.check_params(p) == []
    upper = np.array([p.arena_size, p.arena_size, p.ceiling])
    for name in ("pos", "target"):
        x = getattr(s, name)
        assert np.all((x > 0.0) & (x < upper)), f"{name} outside the arena"
    np.testing.assert_array_equal(s.pos, s.start)
    # No start or target inside an obstacle grown by the UAV radius.
    for name in ("pos", "target"):
        x = getattr(s, name)
        inside = np.array([inside_grown_cylinders(x[i], s.obstacles[i], p.uav_radius)
                           for i in range(b)])
        assert not inside.any(), f"{inside.sum()} {name}s inside an obstacle"
    # Obstacles: positive size, standing in the arena; some can be overflown, some cannot.
    ob = s.obstacles
    assert np.all(ob[..., 2] > 0) and np.all(ob[..., 3] > 0)
    assert np.all((ob[..., :2] > 0) & (ob[..., :2] < p.arena_size))
    low = ob[..., 3] < p.ceiling
    assert 0.05 < low.mean() < 0.95
    # Starts pairwise apart: no two UAVs can collide on the first step, whatever they do.
    first_step_reach = np.sqrt(3.0) * p.max_accel * p.dt ** 2  # max displacement from rest
    d = np.linalg.norm(s.pos[:, :, None] - s.pos[:, None], axis=-1) + np.eye(n) * 1e6
    assert d.min() > p.collision_distance + 2 * first_step_reach
    # Each target is not reached at the start.
    assert np.linalg.norm(s.target - s.pos, axis=-1).min() > p.arrival_radius
    # Fresh episode.
    assert np.all(s.vel == 0.0) and not s.arrived.any() and not s.crashed.any()
    assert np.all(s.t == 0)


def test_reset_layouts_differ_across_keys(reset_batch):
    s = reset_batch.s
    flat = np.concatenate([s.obstacles.reshape(len(s.t), -1), s.pos.reshape(len(s.t), -1)], -1)
    assert len(np.unique(np.round(flat, 4), axis=0)) == len(flat)


def test_reset_observation_and_base_coverage(reset_batch):
    env, p, s, obs = reset_batch.env, reset_batch.p, reset_batch.s, reset_batch.obs
    assert obs.shape == (len(s.t), env.num_uavs, env.obs_size) and obs.dtype == np.float32
    assert np.all(np.isfinite(obs))
    b = env.obs_layout.decode(obs)
    scale = np.array([p.arena_size / 2, p.arena_size / 2, p.ceiling / 2])
    np.testing.assert_allclose(b.position, s.pos / scale - 1.0, atol=1e-5)
    assert np.all(b.velocity == 0.0)
    np.testing.assert_allclose(b.time_left, 1.0)
    # The ground under the base is already covered at reset (and so is never paid for).
    cell = p.arena_size / env.grid_size
    ij = np.floor(s.pos[..., :2] / cell).astype(int)
    b_idx = np.repeat(np.arange(len(s.t)), env.num_uavs)
    assert s.covered[b_idx, ij[..., 0].ravel(), ij[..., 1].ravel()].all()
    expected = np.array([footprint_cells(s.pos[i], p, env.grid_size) for i in range(50)])
    np.testing.assert_array_equal(s.covered[:50], expected)


def test_first_hover_step_pays_no_coverage_for_the_base(J, params):
    for k in range(5):
        _, s = J.reset(jax.random.PRNGKey(k), params)
        out = do_step(J, s, params)
        assert out.info["reward_components"][0, 2] == 0.0


def test_check_params_flags_invalid_ranges(env, params):
    assert env.check_params(params) == []
    assert env.check_params(params.replace(start_x=(10.0, 50.0)))
    assert env.check_params(params.replace(target_x=(150.0, 190.0)))


@pytest.mark.parametrize("bad", [dict(num_uavs=0), dict(num_uavs=2.0), dict(grid_size=True),
                                 dict(num_obstacles=-1)])
def test_constructor_rejects_bad_shapes(bad):
    with pytest.raises(ValueError):
        UAVEnv(**bad)
