"""Helpers of the UAV world's tests: references computed in NumPy, jit with trace counts,
hand-made states and one jitted step."""

from __future__ import annotations

from types import SimpleNamespace

import jax
import numpy as np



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



def do_step(J, state, params, action=None, key=0):
    """One jitted env step; returns (obs, state, reward, done, info) as NumPy plus the jax state."""
    a = np.zeros((N, 3), np.float32) if action is None else np.asarray(action, np.float32)
    obs, new_state, rew, done, info = J.step(jax.random.PRNGKey(key), state, a, params)
    return SimpleNamespace(obs=np.asarray(obs), state=new_state, s=np_tree(new_state),
                           reward=np.asarray(rew), done=np.asarray(done), info=np_tree(info))

