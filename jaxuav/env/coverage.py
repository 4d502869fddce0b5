"""The team coverage map: camera footprints and the local patches UAVs observe.

Only the cells in a (2w+1) x (2w+1) window around each UAV's cell are read or written; the one
whole-grid operation per step is the count of covered cells (a G^2 sum of bools).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuav.env.types import EnvParams


def cell_size(params: EnvParams, grid_size: int) -> jax.Array:
    return params.arena_size / grid_size


def footprint_radius(z: jax.Array, params: EnvParams) -> jax.Array:
    """(N,) m: camera footprint radius on the ground, growing with altitude up to a cap."""
    return jnp.minimum(params.footprint_slope * jnp.maximum(z, 0.0), params.footprint_cap)


def _window(pos: jax.Array, params: EnvParams, grid_size: int, half: int):
    """Cell indices (N, W, W) of the window of half-width `half` around each UAV's cell."""
    cell = cell_size(params, grid_size)
    centre = jnp.clip(jnp.floor(pos[:, :2] / cell).astype(jnp.int32), 0, grid_size - 1)
    offsets = jnp.arange(-half, half + 1)
    ix = centre[:, 0, None, None] + offsets[None, :, None]
    iy = centre[:, 1, None, None] + offsets[None, None, :]
    inside = (ix >= 0) & (ix < grid_size) & (iy >= 0) & (iy < grid_size)
    return ix, iy, inside


def update(covered: jax.Array, pos: jax.Array, active: jax.Array, params: EnvParams,
           half: int) -> tuple[jax.Array, jax.Array]:
    """Mark the cells whose centre lies in an active UAV's footprint.

    covered (G, G) bool; pos (N, 3) m; active (N,) bool; half: window half-width in cells, which
    must satisfy (half - 0.5) * cell >= footprint_cap for the footprint to fit (checked by UAVEnv).
    Returns the new map and the number of newly covered cells () int32.
    """
    g = covered.shape[0]
    cell = cell_size(params, g)
    ix, iy, inside = _window(pos, params, g, half)
    cx = (ix + 0.5) * cell - pos[:, 0, None, None]
    cy = (iy + 0.5) * cell - pos[:, 1, None, None]
    r = footprint_radius(pos[:, 2], params)[:, None, None]
    hit = inside & (cx * cx + cy * cy <= r * r) & active[:, None, None]
    new_covered = covered.at[jnp.clip(ix, 0, g - 1), jnp.clip(iy, 0, g - 1)].max(hit)
    # Counting by the change of the total pays a cell seen by two UAVs in one step once; the
    # reduction over G^2 bools is cheaper than de-duplicating the N (2w+1)^2 window entries.
    new_cells = jnp.sum(new_covered, dtype=jnp.int32) - jnp.sum(covered, dtype=jnp.int32)
    return new_covered, new_cells


def patch(covered: jax.Array, pos: jax.Array, params: EnvParams, half: int) -> jax.Array:
    """(N, (2h+1)^2) float32: coverage around each UAV's cell; cells outside the arena read 1."""
    g = covered.shape[0]
    ix, iy, inside = _window(pos, params, g, half)
    vals = covered[jnp.clip(ix, 0, g - 1), jnp.clip(iy, 0, g - 1)] | ~inside
    return vals.reshape(pos.shape[0], -1).astype(jnp.float32)
