"""The team coverage map: camera footprints and the local patches UAVs observe.

The footprint update is a dense, vectorised compare over the grid (see `update` for why); the
observed patch reads only the (2h+1)^2 cells around each UAV.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuav.envs.uav.types import EnvParams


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


def update(covered: jax.Array, pos: jax.Array, active: jax.Array, params: EnvParams
           ) -> tuple[jax.Array, jax.Array]:
    """Mark the cells whose centre lies in an active UAV's footprint.

    covered (G, G) bool; pos (N, 3) m; active (N,) bool.
    Returns the new map and the number of newly covered cells () int32; a cell seen by two
    UAVs in the same step counts once.

    The test is separable, (cx - x)^2 <= r^2 - (cy - y)^2, so it costs N G^2 compares of
    precomputed (N, G) rows and columns. Measured on a 2-core CPU at 4,096 envs x 4 UAVs, this
    dense form is 1.6x faster than scattering into the (2w+1)^2 cells around each UAV, because
    XLA:CPU runs scatters element by element while the dense compare vectorises.
    """
    g = covered.shape[0]
    centres = (jnp.arange(g) + 0.5) * cell_size(params, g)
    dx2 = (centres[None, :] - pos[:, 0:1]) ** 2  # (N, G) over cell rows i
    dy2 = (centres[None, :] - pos[:, 1:2]) ** 2  # (N, G) over cell columns j
    r = footprint_radius(pos[:, 2], params)
    reach = jnp.where(active, r * r, -1.0)[:, None] - dx2  # (N, G): r^2 - dx^2, < 0 if inactive
    hit = jnp.any(dy2[:, None, :] <= reach[:, :, None], axis=0)  # (G, G)
    new = hit & ~covered
    return covered | new, jnp.sum(new, dtype=jnp.int32)


def patch(covered: jax.Array, pos: jax.Array, params: EnvParams, half: int) -> jax.Array:
    """(N, (2h+1)^2) float32: coverage around each UAV's cell; cells outside the arena read 1."""
    g = covered.shape[0]
    ix, iy, inside = _window(pos, params, g, half)
    vals = covered[jnp.clip(ix, 0, g - 1), jnp.clip(iy, 0, g - 1)] | ~inside
    return vals.reshape(pos.shape[0], -1).astype(jnp.float32)
