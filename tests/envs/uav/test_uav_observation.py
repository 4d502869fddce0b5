"""Observation and global state: sizes, the layout defined once, visibility, range rays."""

from __future__ import annotations

import re
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import stored_jit
from jaxuav.envs.uav import UAVEnv
from jaxuav.envs.uav.obs_layout import NeighbourSlot, ObsBlocks, ObsLayout, ObstacleSlot

from uav_fixtures import *  # noqa: F401,F403  (the module's fixtures)
from uav_helpers import *  # noqa: F401,F403

# ----------------------------------------------------------- observation and global state
@pytest.fixture(scope="module", params=[1, 2, 8])
def sized(request):
    n = request.param
    env = UAVEnv(num_uavs=n)
    p = env.default_params
    _, s = jax.jit(env.reset)(jax.random.PRNGKey(n), p)
    a = jax.random.uniform(jax.random.PRNGKey(0), (n, 3), minval=-1, maxval=1)
    step = jax.jit(env.step)
    out = step(jax.random.PRNGKey(1), s, a, p)
    out = step(jax.random.PRNGKey(2), out[1], a, p)
    gs = jax.jit(env.global_state)(out[1], p)
    return SimpleNamespace(n=n, env=env, out=np_tree(out), gs=np.asarray(gs))


def test_observation_size_independent_of_num_uavs(sized):
    obs, _, rew, done, info = sized.out
    n, env = sized.n, sized.env
    assert env.obs_size == UAVEnv(num_uavs=4).obs_size == 94
    assert obs.shape == (n, env.obs_size) and obs.dtype == np.float32
    assert rew.shape == (n,) and rew.dtype == np.float32
    assert done.shape == (n,) and done.dtype == bool
    assert info["reward_components"].shape == (n, 3)
    assert info["terminated"].shape == () and info["truncated"].shape == ()
    for k in ("arrived", "crashed", "arrived_now", "crash_ground", "crash_obstacle", "crash_uav",
              "fence", "action_nonfinite", "action_clipped"):
        assert info[k].shape == (n,), k
    assert env.action_size == 3
    if n == 1:
        assert info["min_separation"] == np.inf


def test_global_state_contains_all_observations_and_agent_id(sized):
    n, env, gs, obs = sized.n, sized.env, sized.gs, sized.out[0]
    assert gs.shape == (n, env.global_state_size) and gs.dtype == np.float32
    for row in range(n):
        windows = np.lib.stride_tricks.sliding_window_view(gs[row], env.obs_size)
        for j in range(n):
            assert np.any(np.all(np.abs(windows - obs[j]) < 1e-5, -1)), (row, j)
    # Some block of n columns is a one-hot agent id: row i has a single 1, rows all different.
    found = False
    for c in range(gs.shape[1] - n + 1):
        block = gs[:, c:c + n]
        if np.all((block == 0) | (block == 1)) and np.all(block.sum(1) == 1) and \
                len({tuple(r) for r in block}) == n:
            found = True
            break
    assert found, "no one-hot agent-id block in global_state"
    if n > 1:
        assert len({tuple(r) for r in gs}) == n


LAYOUT_SHAPES = [(3, 3, 2, 16), (0, 0, 0, 0), (0, 3, 1, 5), (5, 0, 0, 0), (2, 8, 3, 0)]
# (K, L, patch_half, R, obstacle_velocity, sensor_faults): the layouts of moving and faulty worlds
FLAGGED_SHAPES = [(3, 3, 2, 16, True, True), (2, 1, 0, 4, False, True), (1, 2, 1, 0, True, False)]


@pytest.mark.parametrize("shape", LAYOUT_SHAPES + FLAGGED_SHAPES)
def test_obs_layout_slices_tile_the_observation(shape):
    """The blocks' slices are in ObsBlocks order and tile [0, size) with no gap or overlap."""
    lay = ObsLayout(*shape)
    slices = lay.slices()
    assert list(slices) == list(ObsBlocks._fields)
    stop = 0
    for (name, sl), block_shape in zip(slices.items(), lay.shapes):
        assert sl.start == stop and sl.step is None, name
        assert sl.stop - sl.start == int(np.prod(block_shape)), name
        stop = sl.stop
    assert stop == lay.size
    k, l_, half, r = shape[:4]
    moving, faults = (shape[4:] or (False, False))
    env = UAVEnv(num_neighbours=k, num_obstacles_observed=l_, patch_half=half, num_rays=r,
                 num_intruders=2 if moving else 0, sensor_faults=faults)
    assert env.obs_layout == lay and hash(env.obs_layout) == hash(lay)
    assert env.obs_size == lay.size
    flags = dict(obstacle_velocity=moving, sensor_faults=faults)
    assert ObsLayout.from_size(lay.size, k, l_, r, **flags) == lay  # the patch is left over
    with pytest.raises(ValueError):
        ObsLayout.from_size(lay.size + 1, k, l_, r, **flags)
    # The flags add exactly: 2 per obstacle slot (velocity); 1 per slot and 1 per ray (missing).
    assert lay.size == ObsLayout(k, l_, half, r).size + 2 * l_ * moving + (k + l_ + r) * faults


@pytest.mark.parametrize("shape", LAYOUT_SHAPES + FLAGGED_SHAPES)
def test_obs_layout_decode_inverts_encode(shape):
    lay = ObsLayout(*shape)
    rng = np.random.default_rng(0)
    lead = (2, 3)
    blocks = ObsBlocks(*(rng.normal(size=lead + s).astype(np.float32) for s in lay.shapes))
    obs = np.asarray(lay.encode(blocks))
    assert obs.shape == lead + (lay.size,) and obs.dtype == np.float32
    back = lay.decode(obs)
    assert_trees_close(back, blocks, what="decode(encode(blocks))")
    for name, sl in lay.slices().items():  # decode reads each block from its slice
        np.testing.assert_array_equal(getattr(back, name).reshape(lead + (-1,)), obs[..., sl])
    for fields, decode in [(lay.neighbour_fields(blocks.neighbours), lay.neighbour_fields),
                           (lay.obstacle_fields(blocks.obstacles), lay.obstacle_fields)]:
        assert_trees_close(decode(np.asarray(lay.encode_slots(fields))), fields,
                           what=type(fields).__name__)
    with pytest.raises(ValueError):
        lay.decode(obs[..., 1:])
    with pytest.raises(ValueError):
        lay.encode(blocks._replace(rays=np.zeros(lead + (lay.num_rays + 1,))))


def test_docstring_observation_layout_matches_obs_layout():
    """The sizes and own-state indices UAVEnv's docstring states are those of ObsLayout."""
    doc = UAVEnv.__doc__
    base, per_k, per_l, default = map(int, re.search(
        r"obs_size = (\d+) \+ (\d+) K \+ (\d+) L \+ P\^2 \+ R \((\d+) by default\)",
        doc).groups())
    assert default == UAVEnv().obs_size
    for k, l_, half, r in LAYOUT_SHAPES:
        assert base + per_k * k + per_l * l_ + (2 * half + 1) ** 2 + r == ObsLayout(
            k, l_, half, r).size
    lay = UAVEnv().obs_layout
    assert int(re.search(r"K neighbour slots, nearest first, each (\d+) numbers", doc)[1]) \
        == lay.shapes.neighbours[1]
    assert int(re.search(r"L obstacle slots, nearest surface first, each (\d+) numbers",
                         doc)[1]) == lay.shapes.obstacles[1]
    stated = [slice(int(a), int(b) if b else int(a) + 1)
              for a, b in re.findall(r"^ +\[(\d+)(?::(\d+))?\] ", doc, re.MULTILINE)]
    own = ObsBlocks._fields[:ObsBlocks._fields.index("neighbours")]
    assert stated == [lay.slices()[name] for name in own]


def test_observation_own_features_layout(J, scene, params, env):
    s = scene(pos={0: [50, 150, 45]}, vel={0: [6, -3, 2]}, target={0: [170, 100, 15]}, t=50)
    o = env.obs_layout.decode(np.asarray(J.observe(s, params))[0])
    np.testing.assert_allclose(o.position, [50 / 100 - 1, 150 / 100 - 1, 45 / 30 - 1], atol=1e-6)
    np.testing.assert_allclose(o.velocity, [6 / 12, -3 / 12, 2 / 4], atol=1e-6)
    vec = np.array([120.0, -50.0, -30.0])
    np.testing.assert_allclose(o.target_vector, vec / [100, 100, 30], atol=1e-6)
    np.testing.assert_allclose(o.target_direction, vec / np.linalg.norm(vec), atol=1e-6)
    np.testing.assert_allclose(o.target_distance, np.linalg.norm(vec) / 200, atol=1e-6)
    np.testing.assert_allclose(o.time_left, 1 - 50 / 200, atol=1e-6)


def test_observation_coverage_patch_layout(J, scene, params, env):
    lay = env.obs_layout
    pw = 2 * env.patch_half + 1
    covered = np.zeros((env.grid_size, env.grid_size), bool)
    covered[11, 10] = True  # UAV 0 sits in cell (10, 10): this is offset (+1, 0)
    s = scene(pos={0: [105, 105, 30], 1: [1, 1, 30]}, covered=covered)
    obs = np.asarray(J.observe(s, params))
    patch = lay.decode(obs[0]).patch.reshape(pw, pw)
    expected = np.zeros((pw, pw))
    expected[env.patch_half + 1, env.patch_half] = 1.0
    np.testing.assert_array_equal(patch, expected)
    # In the corner cell (0, 0), cells outside the arena read as covered.
    corner = lay.decode(obs[1]).patch.reshape(pw, pw)
    h = env.patch_half
    assert np.all(corner[:h, :] == 1.0) and np.all(corner[:, :h] == 1.0)
    assert np.all(corner[h:, h:] == 0.0)


@pytest.mark.parametrize("status", ["flying", "arrived", "crashed"])
def test_neighbour_visibility(J, scene, params, env, status):
    k = env.num_neighbours
    pos = {0: [100, 100, 20],
           1: [130, 100, 20],  # 30 m: visible
           2: [100, 140, 55],  # 40 m horizontally but 53 m in 3D: not visible
           3: [100, 80, 20]}  # 20 m: visible only while flying
    vel = {0: [1, 0, 0], 1: [3, -2, 1]}
    kw = {} if status == "flying" else {status: {3: True}}
    obs = np.asarray(J.observe(scene(pos=pos, vel=vel, **kw), params))
    slots = env.obs_layout.decode(obs).neighbours  # (N, K, 7)

    def slot(rel_pos, rel_vel):
        return env.obs_layout.encode_slots(NeighbourSlot(
            rel_pos=np.array(rel_pos) / 50, rel_vel=np.array(rel_vel) / 12, visible=np.array(1.0),
            missing=np.zeros(0)))

    uav1, uav3 = slot([30, 0, 0], [2, -2, 1]), slot([0, -20, 0], [-1, 0, 0])
    expected = [uav3, uav1] if status == "flying" else [uav1]  # nearest first
    expected += [np.zeros_like(uav1)] * (k - len(expected))
    np.testing.assert_allclose(slots[0], np.stack(expected), atol=1e-6)
    # UAV 2 sees nobody (all others beyond 50 m in 3D).
    assert np.all(slots[2] == 0.0)
    # UAV 1 sees UAV 3 (36 m away) only while it flies.
    of_1 = env.obs_layout.neighbour_fields(slots[1])
    sees = np.any(np.all(np.abs(of_1.rel_pos - np.array([-30, -20, 0]) / 50) < 1e-5, -1)
                  & (of_1.visible == 1))
    assert sees == (status == "flying")


def test_obstacle_visibility(J, scene, params, env):
    obstacles = {0: [100, 140, 10, 40],  # surface 30 m away: visible
                 1: [170, 100, 10, 40]}  # surface 60 m away: not visible
    s = scene(pos={0: [100, 100, 30]}, obstacles=obstacles)
    slots = env.obs_layout.decode(np.asarray(J.observe(s, params))[0]).obstacles  # (L, 6)
    expected = env.obs_layout.encode_slots(ObstacleSlot(
        to_surface=np.array([0, 30 / 50]), surface=np.array(30 / 50),
        above=np.array((40 - 30) / 60), radius=np.array(10 / 50), visible=np.array(1.0),
        velocity=np.zeros(0), missing=np.zeros(0)))
    np.testing.assert_allclose(slots[0], expected, atol=1e-5)
    assert np.all(slots[1:] == 0.0)


@pytest.mark.parametrize("shape", [dict(num_uavs=1, num_obstacles=0),
                                   dict(num_uavs=2, num_neighbours=0, num_obstacles_observed=0,
                                        patch_half=0, num_rays=0),
                                   dict(num_uavs=8, num_neighbours=7, num_obstacles_observed=8)])
def test_unusual_shapes_work(shape):
    env = UAVEnv(**shape)
    p = env.default_params
    obs, s = stored_jit(env.reset)(jax.random.PRNGKey(0), p)
    a = jnp.ones((env.num_uavs, 3))
    obs, s, r, d, info = stored_jit(env.step)(jax.random.PRNGKey(1), s, a, p)
    assert obs.shape == (env.num_uavs, env.obs_size)
    assert np.all(np.isfinite(np.asarray(obs))) and np.all(np.isfinite(np.asarray(r)))
    assert stored_jit(env.global_state)(s, p).shape == (env.num_uavs, env.global_state_size)



def test_range_rays_match_marching_along_each_ray():
    """Each ray's reading equals the first point, marching 5 cm at a time, that is inside a
    cylinder taller than the UAV (radius grown by uav_radius) or outside the arena."""
    env = UAVEnv(num_uavs=8, num_rays=16)
    p = env.default_params
    _, state = jax.jit(env.reset)(jax.random.key(11), p)
    k_xy, k_z = jax.random.split(jax.random.key(12))
    xy = jax.random.uniform(k_xy, (8, 2), minval=40.0, maxval=160.0)
    xy = xy.at[0].set(state.obstacles[0, :2])  # over (or in) an obstacle's footprint
    xy = xy.at[1].set(jnp.array([3.0, 100.0]))  # next to a wall
    z = jax.random.uniform(k_z, (8,), minval=5.0, maxval=55.0)
    state = state.replace(pos=jnp.concatenate([xy, z[:, None]], -1))
    rays = np.asarray(jax.jit(env.observe)(state, p))[:, -16:] * p.sensing_radius

    obstacles = np.asarray(state.obstacles)
    s = np.arange(0.0, p.sensing_radius + 0.05, 0.05)
    for i, (x, y, alt) in enumerate(np.asarray(state.pos)):
        for k in range(16):
            angle = 2 * np.pi * k / 16
            px, py = x + s * np.cos(angle), y + s * np.sin(angle)
            blocked = (px < 0) | (px > p.arena_size) | (py < 0) | (py > p.arena_size)
            for ox, oy, r, h in obstacles:
                if alt < h:
                    blocked |= np.hypot(px - ox, py - oy) < r + p.uav_radius
            want = s[np.argmax(blocked)] if blocked.any() else p.sensing_radius
            assert abs(rays[i, k] - want) < 0.06, (i, k, rays[i, k], want)
    if z[0] < obstacles[0, 3]:  # UAV 0, on obstacle 0's axis below its top, reads 0 all round
        np.testing.assert_array_equal(rays[0], 0.0)
    assert rays[1, 8] == pytest.approx(3.0, abs=1e-4)  # ray 8 points along -x, to the wall
