"""Tests of the multi-UAV environment `jaxuav.env` (DESIGN.md section 3, UAVEnv docstring).

Organisation:
  * compile-once, vmap == loop, determinism, vmapped params;
  * invariants over long random and adversarial rollouts under AutoResetWrapper;
  * one hand-built state per mechanic (collision, obstacle, ground, arrival, coverage, geofence,
    separation, action sanitising, reward weights, termination / truncation);
  * reset scenarios over 2,000 keys; observation / global-state shapes and layout; visibility;
  * the AutoResetWrapper; wind.

Every distinct jitted function is compiled once per module (module-scoped fixtures); physical
parameters are changed as data, which must not recompile.
"""

from __future__ import annotations

import collections
import functools
import re
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from jaxuav.env import AutoResetWrapper

from jaxuav.envs.uav import UAVEnv
from jaxuav.envs.uav.obs_layout import NeighbourSlot, ObsBlocks, ObsLayout, ObstacleSlot

N = 4  # UAVs in the main test env
T_ROLL, B_ROLL = 400, 16  # long rollouts: steps x envs
TOL = 1e-4  # m or m/s: slack for float32 in geometric invariants


# ------------------------------------------------------------------------------------ helpers
def crash_causes(stats) -> np.ndarray:
    """(..., 3) crashes by cause (ground, obstacle, UAV) from episode statistics."""
    return np.stack([np.asarray(stats[f"crash_{c}"]) for c in ("ground", "obstacle", "uav")], -1)


def np_tree(tree):
    return jax.tree.map(np.asarray, tree)


def assert_trees_close(a, b, rtol=0.0, atol=0.0, what=""):
    """Same structure, shapes and dtypes; equal values (exact by default, NaN == NaN)."""
    pa, ta = jax.tree_util.tree_flatten_with_path(a)
    pb, tb = jax.tree_util.tree_flatten_with_path(b)
    assert ta == tb, f"{what}: tree structures differ"
    for (path, x), (_, y) in zip(pa, pb):
        name = f"{what}{jax.tree_util.keystr(path)}"
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape, f"{name}: shape {x.shape} != {y.shape}"
        assert x.dtype == y.dtype, f"{name}: dtype {x.dtype} != {y.dtype}"
        if x.dtype.kind in "biu":
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            np.testing.assert_allclose(x, y, rtol=rtol, atol=atol, err_msg=name)


def counted_jit(fn, counts, name):
    """jax.jit(fn), counting in counts[name] how many times it is traced."""

    def traced(*args):
        counts[name] += 1
        return fn(*args)

    return jax.jit(traced)


def footprint_cells(positions, params, grid):
    """(G, G) bool reference: cells whose centre lies within the footprint of some position."""
    cell = params.arena_size / grid
    centres = (np.arange(grid) + 0.5) * cell
    cx, cy = np.meshgrid(centres, centres, indexing="ij")
    out = np.zeros((grid, grid), bool)
    for x, y, z in np.asarray(positions, np.float64).reshape(-1, 3):
        r = min(params.footprint_slope * max(z, 0.0), params.footprint_cap)
        out |= (cx - x) ** 2 + (cy - y) ** 2 <= r * r
    return out


def inside_grown_cylinders(points, obstacles, margin):
    """(P,) bool reference: point inside some cylinder (x, y, r, h) grown horizontally by margin."""
    points, obstacles = np.asarray(points, np.float64), np.asarray(obstacles, np.float64)
    d = np.linalg.norm(points[:, None, :2] - obstacles[None, :, :2], axis=-1)
    inside = (d < obstacles[None, :, 2] + margin) & (points[:, None, 2] < obstacles[None, :, 3])
    return np.any(inside, axis=-1)


# ----------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def env():
    return UAVEnv(num_uavs=N)


@pytest.fixture(scope="module")
def params(env):
    return env.default_params


@pytest.fixture(scope="module")
def J(env):
    """The single-env functions, jitted once for the module; J.counts counts their traces."""
    counts = collections.Counter()
    wrapper = AutoResetWrapper(env)
    return SimpleNamespace(
        counts=counts,
        wrapper=wrapper,
        reset=counted_jit(env.reset, counts, "reset"),
        step=counted_jit(env.step, counts, "step"),
        observe=counted_jit(env.observe, counts, "observe"),
        global_state=counted_jit(env.global_state, counts, "global_state"),
        wreset=counted_jit(wrapper.reset, counts, "wreset"),
        wstep=counted_jit(wrapper.step, counts, "wstep"),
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


def do_step(J, state, params, action=None, key=0):
    """One jitted env step; returns (obs, state, reward, done, info) as NumPy plus the jax state."""
    a = np.zeros((N, 3), np.float32) if action is None else np.asarray(action, np.float32)
    obs, new_state, rew, done, info = J.step(jax.random.PRNGKey(key), state, a, params)
    return SimpleNamespace(obs=np.asarray(obs), state=new_state, s=np_tree(new_state),
                           reward=np.asarray(rew), done=np.asarray(done), info=np_tree(info))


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


# ------------------------------------------------------------------------------- rollouts
def adversarial_actions(t, b, n):
    """16 adversarial policies, one per env (see ADV)."""
    a = np.zeros((t, b, n, 3), np.float32)
    a[:, ADV["plus"]] = 1.0
    a[:, ADV["minus"]] = -1.0
    a[:, ADV["huge"]] = 1e30
    a[:, ADV["neg_huge"]] = -3.4e38
    a[:, ADV["nan"]] = np.nan
    a[:, ADV["inf"]] = np.inf
    a[:, ADV["neg_inf"]] = -np.inf
    a[:, ADV["alternating"]] = np.where(np.arange(t) % 2 == 0, 1.0, -1.0)[:, None, None]
    a[:, ADV["dive"]] = [0.3, 0.0, -1.0]
    a[:, ADV["climb"]] = [0.3, 0.0, 1.0]
    a[:, ADV["wall_px"]] = [1.0, 0.0, 0.0]
    a[:, ADV["wall_mx"]] = [-1.0, 0.0, 0.0]
    a[:, ADV["wall_py"]] = [0.0, 1.0, 0.2]
    a[:, ADV["wall_my"]] = [0.0, -1.0, -0.05]
    rng = np.random.default_rng(0)
    specials = np.array([np.nan, np.inf, -np.inf, 1e38, -1e38, 3.4e38, 0, 1, -1, 0.5, -2.0],
                        np.float32)
    a[:, ADV["mixed"]] = rng.choice(specials, size=(t, n, 3))
    a[:, ADV["big_random"]] = rng.normal(size=(t, n, 3)) * 10.0
    return a


ADV = {name: i for i, name in enumerate(
    ["plus", "minus", "huge", "neg_huge", "nan", "inf", "neg_inf", "alternating", "dive", "climb",
     "wall_px", "wall_mx", "wall_py", "wall_my", "mixed", "big_random"])}


@pytest.fixture(scope="module")
def rollout_fn(env):
    """jit: B_ROLL envs under AutoResetWrapper, scanned over T_ROLL given actions."""
    wrapper = AutoResetWrapper(env)

    def rollout(key, actions, params):
        t, b = actions.shape[:2]
        k_reset, k_steps = jax.random.split(key)
        _, s0 = jax.vmap(wrapper.reset, (0, None))(jax.random.split(k_reset, b), params)

        def body(s, xs):
            k, a = xs
            obs, s2, r, d, info = jax.vmap(wrapper.step, (0, 0, 0, None))(
                jax.random.split(k, b), s, a, params)
            obs_of_state = jax.vmap(env.observe, (0, None))(s2.env_state, params)
            return s2, dict(obs=obs, state=s2, reward=r, done=d, info=info,
                            obs_of_state=obs_of_state)

        _, out = jax.lax.scan(body, s0, (jax.random.split(k_steps, t), actions))
        return s0, out

    return jax.jit(rollout)


def _run_rollout(rollout_fn, key, actions, params):
    s0, out = rollout_fn(jax.random.PRNGKey(key), jnp.asarray(actions), params)
    ro = np_tree(out)
    ro.update(s0=np_tree(s0), params=params, actions=actions)
    # The env state before each step: the initial state, then the states the wrapper returned.
    ro["prev"] = jax.tree.map(lambda a0, a: np.concatenate([a0[None], a[:-1]], 0),
                              ro["s0"], ro["state"])
    return ro


@pytest.fixture(scope="module")
def random_rollout(rollout_fn, params, env):
    a = jax.random.uniform(jax.random.PRNGKey(11), (T_ROLL, B_ROLL, N, 3), minval=-1, maxval=1)
    return _run_rollout(rollout_fn, 1, np.asarray(a), params)


@pytest.fixture(scope="module")
def windy_short_rollout(rollout_fn, params):
    """Other physical numbers (same compiled rollout): short episodes, wind, slower UAVs."""
    p = params.replace(max_steps=50, wind_std=1.5, max_speed_h=9.0, max_speed_v=3.0,
                       collision_distance=4.0, safe_distance=15.0)
    a = jax.random.uniform(jax.random.PRNGKey(12), (T_ROLL, B_ROLL, N, 3), minval=-1.5,
                           maxval=1.5)
    return _run_rollout(rollout_fn, 2, np.asarray(a), p)


@pytest.fixture(scope="module")
def adversarial_rollout(rollout_fn, params):
    return _run_rollout(rollout_fn, 3, adversarial_actions(T_ROLL, B_ROLL, N), params)


@pytest.fixture(scope="module", params=["random_rollout", "windy_short_rollout",
                                        "adversarial_rollout"])
def rollout(request):
    return request.getfixturevalue(request.param)


def _es(ro):
    """The env states the wrapper returned, (T, B, ...)."""
    return ro["state"].env_state


def test_rollout_positions_inside_arena(rollout, env):
    p = rollout["params"]
    upper = np.array([p.arena_size, p.arena_size, p.ceiling])
    for name, pos in [("s0", rollout["s0"].env_state.pos), ("state", _es(rollout).pos)]:
        assert np.all(pos >= -TOL), f"{name}: position below 0 (min {pos.min(axis=(0, 1, 2))})"
        assert np.all(pos <= upper + TOL), f"{name}: position above the box"
    # The final observation of a finished episode (before the reset) is inside the box too.
    own = env.obs_layout.decode(rollout["info"]["final_obs"]).position
    assert np.all(np.abs(own) <= 1.0 + 1e-5)


def test_rollout_speed_limits(rollout, env):
    p = rollout["params"]
    vel = _es(rollout).vel
    hspeed = np.linalg.norm(vel[..., :2], axis=-1)
    assert hspeed.max() <= p.max_speed_h + TOL
    assert np.abs(vel[..., 2]).max() <= p.max_speed_v + TOL
    final_vel = env.obs_layout.decode(rollout["info"]["final_obs"]).velocity  # before any reset
    assert np.all(np.abs(final_vel) <= 1.0 + 1e-5)


def test_rollout_everything_finite(rollout):
    """obs, state, reward, done and every info entry are finite; min_separation may be +inf
    (fewer than two UAVs flying), but never NaN or negative."""
    state = rollout["state"]
    stats_metrics = dict(state.stats.metrics)
    info = dict(rollout["info"])
    step_metrics = dict(info.pop("metrics"))
    episode = dict(info.pop("episode"))
    min_seps = {"info.min_separation": info.pop("min_separation"),
                "info.metrics.min_separation": step_metrics.pop("min_separation"),
                "episode.min_separation": episode.pop("min_separation"),
                "stats.min_separation": stats_metrics.pop("min_separation")}
    groups = {"obs": rollout["obs"], "env_state": state.env_state, "reward": rollout["reward"],
              "stats": state.stats.replace(metrics=stats_metrics)}
    groups.update(info=info, step_metrics=step_metrics, episode=episode)
    for group, tree in groups.items():
        for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
            leaf = np.asarray(leaf)
            if leaf.dtype.kind == "f":
                assert np.all(np.isfinite(leaf)), f"{group}{jax.tree_util.keystr(path)}"
    for name, v in min_seps.items():
        assert not np.any(np.isnan(v)) and np.all(v >= 0.0), name


def test_rollout_coverage_never_decreases_within_episode(rollout):
    cont = ~rollout["info"]["episode_done"]  # (T, B): the returned state continues the episode
    cur, prev = _es(rollout).covered, rollout["prev"].env_state.covered
    lost = prev & ~cur  # (T, B, G, G)
    assert not np.any(lost[cont]), "a covered cell became uncovered within an episode"
    prev_frac = prev.mean(axis=(-1, -2))
    assert np.all(rollout["info"]["coverage"] >= prev_frac - 1e-6)  # incl. the final step
    np.testing.assert_allclose(rollout["info"]["coverage"][cont],
                               cur.mean(axis=(-1, -2))[cont], atol=1e-6)


def test_rollout_arrived_and_crashed_are_absorbing(rollout):
    """Once arrived / crashed, always so within an episode; a UAV is never both."""
    prev, info = rollout["prev"].env_state, rollout["info"]
    for key in ("arrived", "crashed"):
        assert np.all(info[key] >= getattr(prev, key)), f"{key} was undone within an episode"
        cont = ~info["episode_done"]
        np.testing.assert_array_equal(getattr(_es(rollout), key)[cont], info[key][cont])
    assert not np.any(info["arrived"] & info["crashed"])
    np.testing.assert_array_equal(info["arrived"] & ~prev.arrived, info["arrived_now"])
    causes = info["crash_ground"] | info["crash_obstacle"] | info["crash_uav"]
    np.testing.assert_array_equal(info["crashed"] & ~prev.crashed, causes)
    exclusive = (info["crash_ground"].astype(int) + info["crash_obstacle"]
                 + info["crash_uav"])
    assert exclusive.max() <= 1, "a crash is attributed to more than one cause"


def test_rollout_stopped_uavs_stay_put(rollout, env):
    """Arrived and crashed UAVs keep their position and have zero velocity until the reset,
    whatever actions they are sent."""
    prev, cur = rollout["prev"].env_state, _es(rollout)
    stopped = (prev.arrived | prev.crashed) & ~rollout["info"]["episode_done"][..., None]
    np.testing.assert_array_equal(cur.pos[stopped], prev.pos[stopped])
    for s in (prev, cur):
        assert np.all(s.vel[s.arrived | s.crashed] == 0.0)
    # At an episode end the final observation still shows stopped UAVs where they were.
    p = rollout["params"]
    end = (prev.arrived | prev.crashed) & rollout["info"]["episode_done"][..., None]
    scale = np.array([p.arena_size / 2, p.arena_size / 2, p.ceiling / 2])
    np.testing.assert_allclose(env.obs_layout.decode(rollout["info"]["final_obs"]).position[end],
                               prev.pos[end] / scale - 1.0, atol=1e-5)


def test_rollout_done_flags_consistent(rollout):
    p, info, prev = rollout["params"], rollout["info"], rollout["prev"].env_state
    flying_after = ~(info["arrived"] | info["crashed"])
    term, trunc = info["terminated"], info["truncated"]
    np.testing.assert_array_equal(term, ~flying_after.any(-1))
    np.testing.assert_array_equal(trunc, (prev.t + 1 >= p.max_steps) & ~term)
    np.testing.assert_array_equal(
        rollout["done"], ~flying_after | term[..., None] | trunc[..., None])
    np.testing.assert_array_equal(info["episode_done"], term | trunc)
    # t counts steps in the episode and restarts at 0 on a new episode.
    np.testing.assert_array_equal(_es(rollout).t, np.where(info["episode_done"], 0, prev.t + 1))


def test_rollout_truncation_exactly_at_max_steps(rollout, env):
    p, info = rollout["params"], rollout["info"]
    t = _es(rollout).t
    assert t.max() <= p.max_steps - 1 and t.min() >= 0
    length = info["episode"]["length"]
    done = info["episode_done"]
    np.testing.assert_array_equal(length[info["truncated"]], p.max_steps)
    assert np.all(length[done] <= p.max_steps)
    np.testing.assert_array_equal(length[done], rollout["prev"].env_state.t[done] + 1)
    # The time-left entry of the final observation of a truncated episode is exactly 0.
    time_left = env.obs_layout.decode(info["final_obs"]).time_left
    np.testing.assert_allclose(time_left[info["truncated"]], 0.0, atol=1e-6)


def test_rollout_episode_ends_happen(random_rollout, windy_short_rollout, adversarial_rollout):
    """The rollouts really exercise resets: truncations with random actions, terminations with
    adversarial ones (else the invariant tests would check little)."""
    assert random_rollout["info"]["episode_done"].sum() >= B_ROLL  # 200-step episodes
    assert random_rollout["info"]["truncated"].any()
    assert windy_short_rollout["info"]["truncated"].sum() >= B_ROLL
    assert adversarial_rollout["info"]["terminated"].sum() >= 10
    for ro in (random_rollout, windy_short_rollout, adversarial_rollout):
        assert ro["info"]["crashed"].any()


def test_rollout_observations_bounded_and_consistent(rollout, env):
    lay = env.obs_layout
    for name in ("obs", "obs_of_state"):
        o = rollout[name]
        assert o.shape == (T_ROLL, B_ROLL, N, env.obs_size)
        assert o.dtype == np.float32
    obs, final = rollout["obs"], rollout["info"]["final_obs"]
    # The returned observation is the observation of the returned state (the new episode's
    # first one after a reset).
    np.testing.assert_allclose(obs, rollout["obs_of_state"], atol=1e-6)
    cont = ~rollout["info"]["episode_done"]
    # Where the episode goes on, final_obs is the returned obs (to float rounding: the two are
    # computed by different fusions, which may contract multiply-adds differently).
    np.testing.assert_allclose(final[cont], obs[cont], atol=1e-6)
    for o in (obs, final):
        b = lay.decode(o)
        nb, ob = lay.neighbour_fields(b.neighbours), lay.obstacle_fields(b.obstacles)
        assert np.abs(o).max() <= 3.0
        assert np.all(np.abs(b.position) <= 1.0 + 1e-5)
        assert np.all(np.abs(b.velocity) <= 1.0 + 1e-5)
        np.testing.assert_allclose(
            np.linalg.norm(b.target_direction, axis=-1)[b.target_distance > 1e-3], 1.0, atol=1e-4)
        assert np.all((b.time_left >= 0.0) & (b.time_left <= 1.0))
        masks = np.concatenate([nb.visible, ob.visible, b.patch], -1)
        assert np.all((masks == 0.0) | (masks == 1.0))
        assert np.all((b.rays >= 0.0) & (b.rays <= 1.0))
        vis = nb.visible == 1.0
        assert np.all(np.linalg.norm(nb.rel_pos, axis=-1)[vis] < 1.0 + 1e-5)
        assert np.all(b.neighbours[~vis] == 0.0)  # empty slots are all zero
        assert np.all(b.obstacles[ob.visible == 0.0] == 0.0)


def test_rollout_reward_is_team_weighted_sum(rollout):
    p, r, comps = rollout["params"], rollout["reward"], rollout["info"]["reward_components"]
    assert r.shape == (T_ROLL, B_ROLL, N) and comps.shape == (T_ROLL, B_ROLL, N, 3)
    np.testing.assert_array_equal(r, np.broadcast_to(r[..., :1], r.shape))
    np.testing.assert_allclose(r, comps @ np.asarray(p.reward_weights), rtol=1e-5, atol=1e-7)
    cells = comps[..., 2] * 20 ** 2  # r_coverage is a whole number of cells / G^2
    np.testing.assert_allclose(cells, np.round(cells), atol=1e-3)
    assert np.all(comps[..., 2] >= 0.0)


def test_rollout_episode_statistics_match_manual_accumulation(rollout):
    """info["episode"] (return, components, length, arrivals, crashes, success, crash causes,
    min separation) equals a manual accumulation over each episode; stats restart after it."""
    info, r = rollout["info"], rollout["reward"]
    ep = info["episode"]
    ret = np.zeros(B_ROLL)
    comps = np.zeros((B_ROLL, 3))
    length = np.zeros(B_ROLL, int)
    causes = np.zeros((B_ROLL, 3), int)
    min_sep = np.full(B_ROLL, np.inf)
    checked = 0
    for t in range(T_ROLL):
        ret += r[t, :, 0]
        comps += info["reward_components"][t, :, 0]
        length += 1
        causes += np.stack([info[k][t].sum(-1) for k in
                            ("crash_ground", "crash_obstacle", "crash_uav")], -1)
        min_sep = np.minimum(min_sep, info["min_separation"][t])
        d = info["episode_done"][t]
        stats = rollout["state"].stats
        np.testing.assert_allclose(ep["return"][t], ret, rtol=1e-4, atol=1e-4)
        np.testing.assert_array_equal(ep["length"][t], length)
        np.testing.assert_array_equal(crash_causes(ep)[t], causes)
        np.testing.assert_allclose(ep["components"][t], comps, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(ep["min_separation"][t], min_sep, rtol=1e-6)
        if d.any():
            checked += d.sum()
            np.testing.assert_allclose(ep["arrivals"][t][d], info["arrived"][t][d].mean(-1))
            np.testing.assert_allclose(ep["crashes"][t][d], info["crashed"][t][d].mean(-1))
            np.testing.assert_array_equal(ep["success"][t][d], info["arrived"][t][d].all(-1))
            np.testing.assert_allclose(ep["coverage"][t][d], info["coverage"][t][d])
        ret[d], comps[d], length[d], causes[d], min_sep[d] = 0.0, 0.0, 0, 0, np.inf
        # The carried statistics restart after an episode end and track the running ones.
        np.testing.assert_allclose(stats.returns[t], ret, rtol=1e-4, atol=1e-4)
        np.testing.assert_array_equal(stats.length[t], length)
        np.testing.assert_array_equal(stats.length[t], rollout["state"].env_state.t[t])
    assert checked >= B_ROLL


def test_adversarial_rollout_events(adversarial_rollout, params):
    ro = adversarial_rollout
    info, pos = ro["info"], _es(ro).pos
    nonfinite, clipped = info["action_nonfinite"], info["action_clipped"]
    for name in ("nan", "inf", "neg_inf"):
        assert np.all(nonfinite[:, ADV[name]] == 3) and np.all(clipped[:, ADV[name]] == 0), name
    for name in ("huge", "neg_huge"):
        assert np.all(clipped[:, ADV[name]] == 3) and np.all(nonfinite[:, ADV[name]] == 0), name
    for name in ("plus", "minus", "alternating", "dive", "climb"):
        assert np.all(nonfinite[:, ADV[name]] == 0) and np.all(clipped[:, ADV[name]] == 0), name
    mixed = ro["actions"][:, ADV["mixed"]]
    np.testing.assert_array_equal(nonfinite[:, ADV["mixed"]], (~np.isfinite(mixed)).sum(-1))
    np.testing.assert_array_equal(clipped[:, ADV["mixed"]],
                                  (np.isfinite(mixed) & (np.abs(mixed) > 1)).sum(-1))
    # Diving UAVs hit the ground; climbing ones are stopped by the ceiling; wall-seekers by walls.
    dive = ADV["dive"]
    assert info["crash_ground"][:, dive].sum() >= 3 * N
    assert info["terminated"][:, dive].sum() >= 3
    climb = ADV["climb"]
    assert info["fence"][:, climb].any()
    assert np.isclose(pos[:, climb, :, 2].max(), params.ceiling, atol=1e-4)
    for name in ("wall_px", "wall_mx", "wall_py", "wall_my"):
        assert info["fence"][:, ADV[name]].any(), name
    assert np.isclose(pos[:, ADV["wall_mx"], :, 0].min(), 0.0, atol=1e-4)
    assert np.isclose(pos[:, ADV["wall_py"], :, 1].max(), params.arena_size, atol=1e-4)
    # NaN / inf actions are treated as 0: those UAVs hover where they started, never crash, and
    # their episodes are truncated at max_steps.
    prev_pos = ro["prev"].env_state.pos
    for name in ("nan", "inf", "neg_inf"):
        e = ADV[name]
        cont = ~info["episode_done"][:, e]
        np.testing.assert_array_equal(pos[:, e][cont], prev_pos[:, e][cont])
        assert not info["crashed"][:, e].any()
        np.testing.assert_array_equal(np.nonzero(info["truncated"][:, e])[0],
                                      [params.max_steps - 1, 2 * params.max_steps - 1])


# ------------------------------------------------------------------ hand-built mechanics
def test_uav_collision_both_crash_far_one_does_not(J, scene, params):
    s = scene(pos={0: [100, 100, 30], 1: [101, 100, 30]})
    out = do_step(J, s, params)
    np.testing.assert_array_equal(out.info["crash_uav"], [True, True, False, False])
    np.testing.assert_array_equal(out.info["crashed"], [True, True, False, False])
    assert not out.info["crash_ground"].any() and not out.info["crash_obstacle"].any()
    np.testing.assert_array_equal(out.done, [True, True, False, False])
    assert not out.info["terminated"] and not out.info["truncated"]
    # r_safety = -(separation_penalty * (1 - 1/10) + crash_penalty * 2) / N; paid once.
    r_time, r_safety, _ = out.info["reward_components"][0]
    np.testing.assert_allclose(r_safety, -(0.05 * 0.9 + 2.0 * 2) / N, rtol=1e-5)
    np.testing.assert_allclose(r_time, -0.005 * 4 / N, rtol=1e-5)
    throttle = np.zeros((N, 3))
    throttle[:2] = 1.0  # full throttle for the crashed pair; the others hover
    out2 = do_step(J, out.state, params, action=throttle)
    r_time2, r_safety2, _ = out2.info["reward_components"][0]
    np.testing.assert_allclose(r_safety2, 0.0, atol=1e-6)  # crash penalty is not paid again
    np.testing.assert_allclose(r_time2, -0.005 * 2 / N, rtol=1e-5)
    np.testing.assert_array_equal(out2.s.pos[:2], out.s.pos[:2])  # crashed UAVs stay put
    assert np.all(out2.s.vel[:2] == 0.0)
    assert not out2.info["crash_uav"].any()  # crashed UAVs are not collided with again


def test_uav_collision_by_closest_approach_within_a_step(J, scene, params):
    """Two UAVs that fly through each other in one step (end 6 m apart) still collide."""
    s = scene(pos={0: [100, 100, 30], 1: [106, 100, 30]}, vel={0: [12, 0, 0], 1: [-12, 0, 0]})
    out = do_step(J, s, params)
    np.testing.assert_allclose(out.s.pos[0, 0], 106.0, atol=1e-4)  # they did swap places
    np.testing.assert_array_equal(out.info["crash_uav"], [True, True, False, False])


def test_obstacle_crash_and_overflying_a_low_obstacle(J, scene, params):
    obstacles = {0: [100, 100, 10, 50], 1: [100, 40, 10, 20]}
    s = scene(pos={0: [110.3, 100, 30],  # inside radius + uav_radius (10.5)
                   1: [100, 89.2, 30],  # 10.8 m from the axis: just outside
                   2: [100, 40, 25],  # above the 20 m obstacle
                   3: [100, 45, 15]},  # inside the low obstacle, below its top
              obstacles=obstacles)
    out = do_step(J, s, params)
    np.testing.assert_array_equal(out.info["crash_obstacle"], [True, False, False, True])
    np.testing.assert_array_equal(out.info["crashed"], [True, False, False, True])
    assert not out.info["crash_ground"].any() and not out.info["crash_uav"].any()
    np.testing.assert_array_equal(
        out.info["crashed"], inside_grown_cylinders(out.s.pos, out.s.obstacles, 0.5))


def test_obstacle_crash_when_a_step_cuts_through_a_corner(J, scene, params):
    # Both ends of the step are outside the grown cylinder (radius 8.5 + 0.5 = 9 m), but the
    # straight path between them passes 8.5 m from its axis: a crash. The same step above the
    # cylinder's top is safe.
    obstacles = {0: [100, 100, 8.5, 40.0]}
    s = scene(pos={0: [97, 108.5, 20], 1: [97, 108.5, 45]},
              vel={0: [12, 0, 0], 1: [12, 0, 0]}, obstacles=obstacles)
    start = np.asarray(s.pos)
    out = do_step(J, s, params)
    assert np.linalg.norm(start[0, :2] - [100, 100]) > 9.0  # both ends outside
    assert np.linalg.norm(start[0, :2] + [6, 0] - [100, 100]) > 9.0
    np.testing.assert_array_equal(out.info["crash_obstacle"][:2], [True, False])


def test_obstacle_slots_rank_tall_obstacles_before_ones_flown_over(J, scene, params, env):
    # UAV 0 at 30 m: a low (10 m) cylinder right below it, a tall one 30 m away. The tall one
    # takes the first slot even though the low one is nearer.
    obstacles = {0: [60, 40, 8, 10], 1: [40, 80, 5, 60]}
    s = scene(pos={0: [60, 40, 30]}, obstacles=obstacles)
    obs = np.asarray(env.observe(s, params))
    lay = env.obs_layout
    slots = lay.obstacle_fields(lay.decode(obs[0]).obstacles)
    radius = float(params.sensing_radius)
    np.testing.assert_array_equal(slots.visible[:2], [1, 1])  # both visible
    assert slots.radius[0] * radius == pytest.approx(5.0, abs=1e-4)  # the tall one (r 5) first
    assert slots.radius[1] * radius == pytest.approx(8.0, abs=1e-4)  # the low one after it
    assert slots.surface[1] < slots.surface[0]  # although nearer (negative: the UAV is over it)


def test_ground_crash(J, scene, params):
    s = scene(pos={0: [100, 100, 0.5], 1: [60, 100, 3.0]}, vel={0: [0, 0, -4], 1: [0, 0, -4]})
    out = do_step(J, s, params)
    np.testing.assert_array_equal(out.info["crash_ground"], [True, False, False, False])
    np.testing.assert_array_equal(out.info["crashed"], [True, False, False, False])
    assert not out.info["fence"][0], "the ground is a crash, not a geofence contact"
    np.testing.assert_allclose(out.s.pos[0], [100, 100, 0.0], atol=1e-5)  # clamped, in the box
    np.testing.assert_allclose(out.s.pos[1], [60, 100, 1.0], atol=1e-5)
    assert np.all(out.s.vel[0] == 0.0)
    p0, p1 = np.asarray(s.pos, np.float64), out.s.pos.astype(np.float64)
    tgt = np.asarray(s.target, np.float64)
    progress = np.linalg.norm(tgt - p0, axis=-1) - np.linalg.norm(tgt - p1, axis=-1)
    np.testing.assert_allclose(out.info["reward_components"][0, 1],
                               (0.01 * progress.sum() - 2.0) / N, rtol=1e-5, atol=1e-7)
    out2 = do_step(J, out.state, params, action=np.tile([0.0, 0.0, 1.0], (N, 1)))
    np.testing.assert_array_equal(out2.s.pos[0], out.s.pos[0])  # a crashed UAV stays put


def test_arrival_once_bonus_once_and_stays_put(J, scene, params):
    s = scene(pos={0: [147, 100, 30],  # 3 m from its target
                   1: [146.9, 44.5, 30]},  # passes 4.5 m from its target during the step
              vel={1: [12, 0, 0]},
              target={0: [150, 100, 30], 1: [150, 40, 30]})
    d_end = np.linalg.norm(np.array([152.9, 44.5, 30]) - np.array([150, 40, 30]))
    assert d_end > 5.0 and np.linalg.norm([3.1, 4.5]) > 5.0  # both segment ends are outside
    out = do_step(J, s, params)
    np.testing.assert_array_equal(out.info["arrived_now"], [True, True, False, False])
    np.testing.assert_array_equal(out.info["arrived"], [True, True, False, False])
    assert not out.info["crashed"].any()
    np.testing.assert_array_equal(out.done, [True, True, False, False])
    np.testing.assert_allclose(out.info["reward_components"][0, 0],
                               (-0.005 * 4 + 1.0 * 2) / N, rtol=1e-5)
    assert np.all(out.s.vel[:2] == 0.0)  # it lands: stops
    # Next step, full throttle: arrived UAVs do not move and the bonus is not paid again.
    out2 = do_step(J, out.state, params, action=np.ones((N, 3)))
    np.testing.assert_array_equal(out2.s.pos[:2], out.s.pos[:2])
    assert np.all(out2.s.vel[:2] == 0.0)
    assert not out2.info["arrived_now"].any()
    np.testing.assert_array_equal(out2.info["arrived"], [True, True, False, False])
    np.testing.assert_allclose(out2.info["reward_components"][0, 0], -0.005 * 2 / N, rtol=1e-5)


@pytest.mark.parametrize("status", ["arrived", "crashed"])
def test_stopped_uav_leaves_play(J, scene, params, status, env):
    """An arrived / crashed UAV is not collided with, does not cover, is not penalised for
    separation and is not visible to others."""
    stopped = {status: {0: True}}
    s = scene(pos={0: [100, 100, 30], 1: [101, 100, 30]}, **stopped)
    out = do_step(J, s, params)
    assert not out.info["crashed"][1:].any()
    np.testing.assert_allclose(out.info["reward_components"][0, 1], 0.0, atol=1e-7)
    assert np.all(env.obs_layout.decode(out.obs[1]).neighbours == 0.0)
    # Coverage: the stopped UAV hovers 30 m over uncovered ground; the others sit 1 m above cell
    # corners, so their footprints (1 m) contain no cell centre. Nothing gets covered.
    s = scene(pos={0: [105, 105, 30], 1: [20, 20, 1], 2: [60, 20, 1], 3: [20, 60, 1]},
              covered=False, **stopped)
    out = do_step(J, s, params)
    assert not out.s.covered.any()
    assert out.info["reward_components"][0, 2] == 0.0


@pytest.mark.parametrize("z, expected_cells", [(5.0, 1), (12.0, 5), (40.0, 9)])
def test_coverage_new_cells_paid_once(J, scene, params, env, z, expected_cells):
    """A UAV over (105, 105) covers the cells whose centre is within min(z, 15) m; paid once."""
    g = env.grid_size
    others = {1: [20, 20, 1], 2: [60, 20, 1], 3: [20, 60, 1]}  # footprints contain no centre
    s = scene(pos={0: [105, 105, z], **others}, covered=False)
    out = do_step(J, s, params)
    expected = footprint_cells(out.s.pos[0], params, g)
    assert expected.sum() == expected_cells
    np.testing.assert_array_equal(out.s.covered, expected)
    np.testing.assert_allclose(out.info["reward_components"][0, 2], expected_cells / g ** 2,
                               rtol=1e-6)
    np.testing.assert_allclose(out.info["coverage"], expected_cells / g ** 2, rtol=1e-6)
    out2 = do_step(J, out.state, params)  # hovering over the same cells pays nothing
    assert out2.info["reward_components"][0, 2] == 0.0
    np.testing.assert_array_equal(out2.s.covered, expected)


def test_coverage_shared_cells_paid_once(J, scene, params, env):
    g = env.grid_size
    s = scene(pos={0: [105, 105, 12], 1: [115, 105, 12], 2: [20, 20, 1], 3: [20, 60, 1]},
              covered=False)
    out = do_step(J, s, params)
    union = footprint_cells(out.s.pos[:2], params, g)
    assert union.sum() == 8  # 5 + 5 cells, 2 of them seen by both UAVs
    np.testing.assert_array_equal(out.s.covered, union)
    np.testing.assert_allclose(out.info["reward_components"][0, 2], 8 / g ** 2, rtol=1e-6)


def test_coverage_matches_reference_at_random_positions(J, scene, params, env):
    """Random positions (edges and corners included) and footprint params: the new coverage
    map equals the NumPy reference and r_coverage counts each new cell once."""
    g = env.grid_size
    rng = np.random.default_rng(5)
    variants = [params, params.replace(footprint_cap=40.0),
                params.replace(footprint_slope=0.5, footprint_cap=9.0)]
    for i in range(30):
        p = variants[i % 3]
        assert env.check_params(p) == []
        while True:
            pos = np.column_stack([rng.uniform(0, 200, N), rng.uniform(0, 200, N),
                                   rng.uniform(1, 59, N)])
            if i % 5 == 0:
                pos[0, :2] = rng.choice([0.0, 200.0], 2)  # a corner
            d = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(N) * 1e3
            if d.min() > p.safe_distance:
                break
        covered = rng.random((g, g)) < 0.3
        out = do_step(J, scene(pos=pos, covered=covered), p)
        assert not out.info["crashed"].any()
        expected = covered | footprint_cells(out.s.pos, p, g)
        np.testing.assert_array_equal(out.s.covered, expected, err_msg=f"case {i}")
        np.testing.assert_allclose(out.info["reward_components"][0, 2],
                                   (expected.sum() - covered.sum()) / g ** 2, rtol=1e-6)


WALLS = {  # name: (position, velocity, action pushing into the wall, axis, wall value)
    "x_max": ([199, 100, 30], [10, 5, 0], [1, 0, 0], 0, 200.0),
    "x_min": ([1, 100, 30], [-10, 5, 0], [-1, 0, 0], 0, 0.0),
    "y_max": ([100, 199, 30], [5, 10, 0], [0, 1, 0], 1, 200.0),
    "y_min": ([100, 1, 30], [5, -10, 0], [0, -1, 0], 1, 0.0),
    "ceiling": ([100, 100, 59], [5, 0, 4], [0, 0, 1], 2, 60.0),
}


@pytest.mark.parametrize("wall", list(WALLS))
def test_geofence_clamps_stops_and_penalises(J, scene, params, wall):
    pos, vel, push, axis, value = WALLS[wall]
    s = scene(pos={0: pos}, vel={0: vel})
    out = do_step(J, s, params)
    expected = np.asarray(pos, float) + 0.5 * np.asarray(vel, float)
    expected[axis] = value
    np.testing.assert_allclose(out.s.pos[0], expected, atol=1e-4)
    expected_vel = np.asarray(vel, float)
    expected_vel[axis] = 0.0
    np.testing.assert_allclose(out.s.vel[0], expected_vel, atol=1e-5)
    np.testing.assert_array_equal(out.info["fence"], [True, False, False, False])
    assert not out.info["crashed"].any()
    p0, p1 = np.asarray(s.pos[0], float), out.s.pos[0].astype(float)
    tgt = np.asarray(s.target[0], float)
    progress = np.linalg.norm(tgt - p0) - np.linalg.norm(tgt - p1)
    np.testing.assert_allclose(out.info["reward_components"][0, 1],
                               (0.01 * progress - 0.05) / N, rtol=1e-5, atol=1e-7)
    # Pushing on into the wall: still clamped, still a contact, penalised again.
    action = np.zeros((N, 3))
    action[0] = push
    out2 = do_step(J, out.state, params, action=action)
    assert np.isclose(out2.s.pos[0, axis], value, atol=1e-4)
    assert out2.s.vel[0, axis] == 0.0
    np.testing.assert_array_equal(out2.info["fence"], [True, False, False, False])
    assert out2.info["reward_components"][0, 1] < 0.0
    # A hovering UAV touching nothing gets no geofence contact.
    assert not do_step(J, scene(), params).info["fence"].any()


def test_separation_penalty_between_safe_and_collision_distance(J, scene, params):
    cases = [  # UAV positions 0..2 along x, expected sum of max(0, 1 - d / 10) over pairs
        ([[100, 100, 30], [106, 100, 30]], 0.4),
        ([[100, 100, 30], [112, 100, 30]], 0.0),
        ([[100, 100, 30], [106, 100, 30], [112, 100, 30]], 0.8),
        ([[100, 100, 30], [100, 100, 37], [100, 104, 30]], 0.3 + 0.6 + (1 - np.hypot(7, 4) / 10)),
    ]
    for pos, closeness in cases:
        out = do_step(J, scene(pos=dict(enumerate(pos))), params)
        assert not out.info["crashed"].any()
        np.testing.assert_allclose(out.info["reward_components"][0, 1],
                                   -0.05 * closeness / N, rtol=1e-5, atol=1e-8)
        d = np.linalg.norm(np.asarray(pos)[:, None] - np.asarray(pos)[None], axis=-1)
        np.testing.assert_allclose(out.info["min_separation"],
                                   d[np.triu_indices(len(pos), 1)].min(), rtol=1e-5)


def test_obstacle_proximity_penalty_below_the_top_only(J, scene, params):
    # Cylinder radius 10 (grown by 0.5): UAV 0 hovers with a 3 m gap beside it below the top,
    # UAV 1 with the same gap above the top of a low one, UAV 2 with a gap 2 m more than the
    # obstacle safe distance.
    safe = float(params.obstacle_safe_distance)
    obstacles = {0: [100, 100, 10, 50], 1: [40, 100, 10, 20], 2: [140, 100, 10, 50]}
    s = scene(pos={0: [113.5, 100, 30], 1: [53.5, 100, 30], 2: [152.5 + safe, 100, 30],
                   3: [100, 180, 30]}, obstacles=obstacles)
    out = do_step(J, s, params)
    assert not out.info["crashed"].any()
    expected = -float(params.obstacle_penalty) * (1 - 3.0 / safe) / N
    np.testing.assert_allclose(out.info["reward_components"][0, 1], expected, rtol=1e-4)


def test_nonfinite_and_out_of_range_actions(J, scene, params):
    s = scene(pos={0: [100, 100, 30]}, vel={1: [3, 0, 1]})
    action = np.array([[np.nan, 0.2, 0.0],
                       [np.inf, -np.inf, np.nan],
                       [2.0, -5.0, 0.5],
                       [1e30, 0.3, -1.0]], np.float32)
    out = do_step(J, s, params, action=action)
    np.testing.assert_array_equal(out.info["action_nonfinite"], [1, 3, 0, 0])
    np.testing.assert_array_equal(out.info["action_clipped"], [0, 0, 2, 1])
    assert out.info["action_nonfinite"].dtype == np.int32
    for leaf in jax.tree.leaves(out.s) + [out.obs, out.reward]:
        assert np.all(np.isfinite(np.asarray(leaf, float)))
    clean = np.array([[0, 0.2, 0], [0, 0, 0], [1, -1, 0.5], [1, 0.3, -1]], np.float32)
    ref = do_step(J, s, params, action=clean)
    assert_trees_close(ref.s, out.s, what="state")
    np.testing.assert_array_equal(ref.obs, out.obs)
    np.testing.assert_array_equal(ref.reward, out.reward)
    assert ref.info["action_nonfinite"].sum() == 0 and ref.info["action_clipped"].sum() == 0


@given(hnp.arrays(np.float32, (N, 3),
                  elements=st.floats(width=32, allow_nan=True, allow_infinity=True)))
@settings(max_examples=60)
def test_action_sanitising_property(J, scene, params, action):
    """Any float32 action: counted as documented, equivalent to the sanitised action."""
    s = scene(pos={0: [100, 100, 30]}, vel={1: [3, -2, 1]})
    out = do_step(J, s, params, action=action)
    finite = np.isfinite(action)
    np.testing.assert_array_equal(out.info["action_nonfinite"], (~finite).sum(-1))
    np.testing.assert_array_equal(out.info["action_clipped"],
                                  (finite & (np.abs(action) > 1)).sum(-1))
    clean = np.clip(np.where(finite, action, 0.0), -1.0, 1.0)
    ref = do_step(J, s, params, action=clean)
    assert_trees_close(ref.s, out.s, what="state")
    assert np.all(np.isfinite(out.obs)) and np.all(np.isfinite(out.reward))


def test_dynamics_semi_implicit_euler_with_speed_limits(J, scene, params):
    s = scene(pos={0: [100, 100, 30], 1: [60, 100, 30]},
              vel={0: [1.0, 2.0, 0.5], 1: [12.0, 0.0, 3.9]})
    action = np.zeros((N, 3), np.float32)
    action[0] = [0.5, -0.25, 0.1]
    action[1] = [1.0, 1.0, 1.0]
    out = do_step(J, s, params, action=action)
    v0 = np.array([1.0, 2.0, 0.5]) + 4.0 * np.array([0.5, -0.25, 0.1]) * 0.5
    np.testing.assert_allclose(out.s.vel[0], v0, rtol=1e-5)
    np.testing.assert_allclose(out.s.pos[0], np.array([100, 100, 30]) + v0 * 0.5, rtol=1e-6)
    vh = np.array([14.0, 2.0]) * 12.0 / np.hypot(14.0, 2.0)  # horizontal norm limited to 12
    np.testing.assert_allclose(out.s.vel[1], [vh[0], vh[1], 4.0], rtol=1e-5)
    # A different speed limit is data: the same compiled step obeys it.
    out = do_step(J, s, params.replace(max_speed_h=5.0, max_speed_v=1.0), action=action)
    np.testing.assert_allclose(np.hypot(*out.s.vel[1, :2]), 5.0, rtol=1e-5)
    np.testing.assert_allclose(out.s.vel[1, 2], 1.0, rtol=1e-6)


def test_weighted_reward_and_changing_weights_does_not_retrace(J, scene, params, env):
    g = env.grid_size
    s = scene(pos={0: [105, 105, 12], 1: [111, 105, 13], 2: [60, 20, 1], 3: [20, 60, 1]},
              vel={0: [2, 0, 0]}, covered=False)
    do_step(J, s, params)  # warm up (compiles at most once)
    traces = J.counts["step"]
    rewards = []
    for w in ([1.0, 1.0, 1.0], [0.0, 0.0, 1.0], [2.0, -1.0, 0.5], [0.0, 0.0, 0.0], [10, 3, 100]):
        out = do_step(J, s, params.replace(reward_weights=jnp.asarray(w, jnp.float32)))
        comps = out.info["reward_components"]
        assert comps.shape == (N, 3) and np.all(comps == comps[:1])
        np.testing.assert_allclose(out.reward, np.full(N, comps[0] @ np.asarray(w)), rtol=1e-5,
                                   atol=1e-8)
        rewards.append(out.reward[0])
    assert J.counts["step"] == traces, "changing reward_weights retraced step"
    assert len(set(np.round(rewards, 7))) == 5
    # The components themselves follow the documented formulas.
    p0, p1 = np.asarray(s.pos, float), out.s.pos.astype(float)
    tgt = np.asarray(s.target, float)
    progress = np.linalg.norm(tgt - p0, axis=-1) - np.linalg.norm(tgt - p1, axis=-1)
    sep = np.linalg.norm(p1[0] - p1[1])
    assert 2.0 < sep < 10.0
    cells = footprint_cells(p1, params, g).sum()
    np.testing.assert_allclose(comps[0], [-0.005,
                                          (0.01 * progress.sum() - 0.05 * (1 - sep / 10)) / N,
                                          cells / g ** 2], rtol=1e-5, atol=1e-8)


def test_termination_when_no_uav_flies(J, scene, params):
    s = scene(pos={3: [100, 100, 0.5]}, vel={3: [0, 0, -4]}, arrived={0: True, 1: True},
              crashed={2: True}, t=10)
    out = do_step(J, s, params)
    assert out.info["terminated"] and not out.info["truncated"]
    assert out.done.all()
    out = do_step(J, scene(crashed={2: True}, t=10), params)
    assert not out.info["terminated"] and not out.info["truncated"]
    np.testing.assert_array_equal(out.done, [False, False, True, False])


@pytest.mark.parametrize("max_steps", [200, 7])
def test_truncation_exactly_at_max_steps(J, scene, params, max_steps):
    p = params.replace(max_steps=max_steps)
    out = do_step(J, scene(t=max_steps - 2), p)
    assert int(out.s.t) == max_steps - 1
    assert not out.info["truncated"] and not out.info["terminated"] and not out.done.any()
    np.testing.assert_allclose(out.obs[:, 13], 1.0 / max_steps, rtol=1e-5)
    out = do_step(J, out.state, p)
    assert int(out.s.t) == max_steps
    assert out.info["truncated"] and not out.info["terminated"]
    assert out.done.all()
    np.testing.assert_allclose(out.obs[:, 13], 0.0, atol=1e-7)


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


@pytest.mark.parametrize("shape", LAYOUT_SHAPES)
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
    k, l_, half, r = shape
    env = UAVEnv(num_neighbours=k, num_obstacles_observed=l_, patch_half=half, num_rays=r)
    assert env.obs_layout == lay and hash(env.obs_layout) == hash(lay)
    assert env.obs_size == lay.size
    assert ObsLayout.from_size(lay.size, k, l_, r) == lay  # the patch is what is left over
    with pytest.raises(ValueError):
        ObsLayout.from_size(lay.size + 1, k, l_, r)


@pytest.mark.parametrize("shape", LAYOUT_SHAPES)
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
        assert_trees_close(decode(np.asarray(ObsLayout.encode_slots(fields))), fields,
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
        return ObsLayout.encode_slots(NeighbourSlot(
            rel_pos=np.array(rel_pos) / 50, rel_vel=np.array(rel_vel) / 12, visible=np.array(1.0)))

    uav1, uav3 = slot([30, 0, 0], [2, -2, 1]), slot([0, -20, 0], [-1, 0, 0])
    expected = [uav3, uav1] if status == "flying" else [uav1]  # nearest first
    expected += [np.zeros_like(uav1)] * (k - len(expected))
    np.testing.assert_allclose(slots[0], np.stack(expected), atol=1e-6)
    # UAV 2 sees nobody (all others beyond 50 m in 3D).
    assert np.all(slots[2] == 0.0)
    # UAV 1 sees UAV 3 (36 m away) only while it flies.
    of_1 = ObsLayout.neighbour_fields(slots[1])
    sees = np.any(np.all(np.abs(of_1.rel_pos - np.array([-30, -20, 0]) / 50) < 1e-5, -1)
                  & (of_1.visible == 1))
    assert sees == (status == "flying")


def test_obstacle_visibility(J, scene, params, env):
    obstacles = {0: [100, 140, 10, 40],  # surface 30 m away: visible
                 1: [170, 100, 10, 40]}  # surface 60 m away: not visible
    s = scene(pos={0: [100, 100, 30]}, obstacles=obstacles)
    slots = env.obs_layout.decode(np.asarray(J.observe(s, params))[0]).obstacles  # (L, 6)
    expected = ObsLayout.encode_slots(ObstacleSlot(
        to_surface=np.array([0, 30 / 50]), surface=np.array(30 / 50),
        above=np.array((40 - 30) / 60), radius=np.array(10 / 50), visible=np.array(1.0)))
    np.testing.assert_allclose(slots[0], expected, atol=1e-5)
    assert np.all(slots[1:] == 0.0)


@pytest.mark.parametrize("shape", [dict(num_uavs=1, num_obstacles=0),
                                   dict(num_uavs=2, num_neighbours=0, num_obstacles_observed=0,
                                        patch_half=0, num_rays=0),
                                   dict(num_uavs=8, num_neighbours=7, num_obstacles_observed=8)])
def test_unusual_shapes_work(shape):
    env = UAVEnv(**shape)
    p = env.default_params
    obs, s = jax.jit(env.reset)(jax.random.PRNGKey(0), p)
    a = jnp.ones((env.num_uavs, 3))
    obs, s, r, d, info = jax.jit(env.step)(jax.random.PRNGKey(1), s, a, p)
    assert obs.shape == (env.num_uavs, env.obs_size)
    assert np.all(np.isfinite(np.asarray(obs))) and np.all(np.isfinite(np.asarray(r)))
    assert env.global_state(s, p).shape == (env.num_uavs, env.global_state_size)


# -------------------------------------------------------------------------- AutoResetWrapper
def test_wrapper_episode_end_returns_new_first_obs_and_final_obs(J, scene, params):
    """All UAVs crash into the ground: the wrapper returns a fresh episode's first observation,
    the finished episode's last observation in final_obs, its statistics, and zeroed stats."""
    s = scene(pos={i: [40 + 40 * i, 100, 0.5] for i in range(N)}, vel=[0, 0, -4], t=17)
    raw = do_step(J, s, params)
    assert raw.info["terminated"]
    _, ws = J.wreset(jax.random.PRNGKey(0), params)
    ws = ws.replace(env_state=s)
    obs, ws2, rew, done, info = J.wstep(jax.random.PRNGKey(5), ws, jnp.zeros((N, 3)), params)
    info = np_tree(info)
    np.testing.assert_array_equal(info["final_obs"], raw.obs)
    np.testing.assert_allclose(info["final_global_state"],
                               np.asarray(J.global_state(raw.state, params)), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(rew), raw.reward)
    np.testing.assert_array_equal(np.asarray(done), raw.done)
    assert info["episode_done"]
    ep = info["episode"]
    np.testing.assert_allclose(ep["return"], raw.reward[0], rtol=1e-6)
    assert ep["length"] == 1 and ep["crashes"] == 1.0 and ep["arrivals"] == 0.0
    assert not ep["success"]
    np.testing.assert_array_equal(crash_causes(ep), [N, 0, 0])
    # The returned state and observation start a new episode.
    new = np_tree(ws2.env_state)
    assert new.t == 0 and not new.arrived.any() and not new.crashed.any()
    assert np.all(new.vel == 0.0) and np.all(new.pos[:, 2] > 0)
    np.testing.assert_allclose(np.asarray(obs), np.asarray(J.observe(ws2.env_state, params)),
                               atol=1e-6)
    assert not np.allclose(np.asarray(obs), raw.obs)
    # The critic's input for the returned obs is the new episode's global state.
    np.testing.assert_allclose(info["global_state"],
                               np.asarray(J.global_state(ws2.env_state, params)), atol=1e-6)
    assert float(ws2.stats.returns) == 0.0 and int(ws2.stats.length) == 0
    np.testing.assert_array_equal(crash_causes(ws2.stats.metrics), 0)


def test_wrapper_without_reset_keeps_the_finished_episode(J, scene, params):
    """reset=False (evaluation reads each env's first episode only): where the episode ends,
    the state, observation and statistics are the finished episode's, not a new one's."""
    s = scene(pos={i: [40 + 40 * i, 100, 0.5] for i in range(N)}, vel=[0, 0, -4], t=17)
    raw = do_step(J, s, params)
    _, ws = J.wreset(jax.random.PRNGKey(0), params)
    ws = ws.replace(env_state=s)
    step = jax.jit(functools.partial(J.wrapper.step, reset=False))
    obs, ws2, rew, done, info = step(jax.random.PRNGKey(5), ws, jnp.zeros((N, 3)), params)
    info = np_tree(info)
    assert info["episode_done"] and info["episode"]["length"] == 1
    np.testing.assert_array_equal(np.asarray(obs), raw.obs)
    assert_trees_close(np_tree(ws2.env_state), np_tree(raw.state), what="env_state")
    assert int(ws2.stats.length) == 1  # still counting: nothing was restarted
    np.testing.assert_allclose(info["global_state"], info["final_global_state"])


def test_wrapper_matches_raw_env_and_restarts_stats(J, params):
    """Without wind, the wrapper's episode is the raw env's: same rewards and obs, final_obs is
    the raw last obs, statistics are the raw sums; then a new episode starts from zero."""
    p = params.replace(max_steps=25)
    obs0, ws = J.wreset(jax.random.PRNGKey(3), p)
    s = ws.env_state
    rng = np.random.default_rng(2)
    raw_rewards, raw_comps, raw_min_sep = [], [], []
    ended_at = None
    for t in range(31):
        a = rng.uniform(-0.5, 0.5, (N, 3)).astype(np.float32)
        wobs, ws, wr, wd, winfo = J.wstep(jax.random.PRNGKey(100 + t), ws, jnp.asarray(a), p)
        wobs, winfo = np.asarray(wobs), np_tree(winfo)
        if ended_at is None:
            obs, s, r, d, info = J.step(jax.random.PRNGKey(7), s, a, p)
            r, info = np.asarray(r), np_tree(info)
            raw_rewards.append(r[0])
            raw_comps.append(info["reward_components"][0])
            raw_min_sep.append(info["min_separation"])
            np.testing.assert_array_equal(np.asarray(wr), r)
            np.testing.assert_array_equal(np.asarray(wd), np.asarray(d))
            # The observation to float32 rounding: the wrapper's program and the raw step's
            # are compiled apart, and XLA may fuse a multiply-add into one FMA in one only.
            np.testing.assert_allclose(winfo["final_obs"], np.asarray(obs), rtol=1e-6,
                                       atol=1e-7)
            ended = bool(info["terminated"] | info["truncated"])
            assert bool(winfo["episode_done"]) == ended
            if not ended:
                np.testing.assert_allclose(wobs, np.asarray(obs), rtol=1e-6, atol=1e-7)
                assert_trees_close(np_tree(ws.env_state), np_tree(s), what="env_state")
                continue
            ended_at = t
            ep = winfo["episode"]
            assert t + 1 == 25 or info["terminated"]
            np.testing.assert_allclose(ep["return"], np.sum(raw_rewards), rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(ep["components"], np.sum(raw_comps, 0), rtol=1e-5,
                                       atol=1e-6)
            assert ep["length"] == t + 1
            np.testing.assert_allclose(ep["arrivals"], info["arrived"].mean())
            np.testing.assert_allclose(ep["crashes"], info["crashed"].mean())
            assert ep["success"] == info["arrived"].all()
            np.testing.assert_allclose(ep["coverage"], info["coverage"])
            np.testing.assert_allclose(ep["min_separation"], np.min(raw_min_sep))
            assert int(ws.env_state.t) == 0 and float(ws.stats.returns) == 0.0
            after = []
        else:
            after.append(float(wr[0]))
            assert not winfo["episode_done"]
            np.testing.assert_allclose(winfo["final_obs"], wobs, rtol=1e-6, atol=1e-7)
            np.testing.assert_allclose(winfo["episode"]["return"], np.sum(after), rtol=1e-5,
                                       atol=1e-6)
            assert winfo["episode"]["length"] == len(after) == int(ws.env_state.t)
    assert ended_at is not None and ended_at < 30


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
