"""Point-mass flight with acceleration and speed limits, the geofence, and action sanitising."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxuav.env.types import EnvParams


class Sanitised(NamedTuple):
    """action (N, 3) finite and in [-1, 1]; per-UAV counts of entries that had to be fixed."""

    action: jax.Array
    nonfinite: jax.Array  # (N,) int32: NaN or +-inf entries, replaced by 0
    clipped: jax.Array  # (N,) int32: finite entries outside [-1, 1], clipped


def sanitise_action(action: jax.Array) -> Sanitised:
    """Replace non-finite entries by 0 and clip the rest to [-1, 1]."""
    action = jnp.asarray(action, jnp.float32)
    finite = jnp.isfinite(action)
    safe = jnp.where(finite, action, 0.0)
    out_of_range = finite & (jnp.abs(safe) > 1.0)
    return Sanitised(
        action=jnp.clip(safe, -1.0, 1.0),
        nonfinite=jnp.sum(~finite, axis=-1, dtype=jnp.int32),
        clipped=jnp.sum(out_of_range, axis=-1, dtype=jnp.int32),
    )


def limit_speed(vel: jax.Array, params: EnvParams) -> jax.Array:
    """Clip horizontal speed (norm of vx, vy) and vertical speed |vz| to their limits."""
    h_speed = jnp.sqrt(jnp.sum(vel[:, :2] ** 2, axis=-1, keepdims=True) + 1e-12)
    scale = jnp.minimum(1.0, params.max_speed_h / h_speed)
    vz = jnp.clip(vel[:, 2:], -params.max_speed_v, params.max_speed_v)
    return jnp.concatenate([vel[:, :2] * scale, vz], axis=-1)


class Motion(NamedTuple):
    """Result of one integration step for N UAVs."""

    pos: jax.Array  # (N, 3) m, inside the arena box (ground z = 0 included)
    vel: jax.Array  # (N, 3) m/s, zero along any axis the geofence stopped
    below_ground: jax.Array  # (N,) bool: the unclamped position had z <= 0
    fence: jax.Array  # (N,) bool: pushed back by a side wall or the ceiling


def integrate(pos: jax.Array, vel: jax.Array, accel: jax.Array, params: EnvParams) -> Motion:
    """Semi-implicit Euler: v' = limit(v + a dt), p' = p + v' dt, then the geofence clamps p'.

    accel (N, 3) m/s^2 (already scaled, wind included).
    """
    vel = limit_speed(vel + accel * params.dt, params)
    raw = pos + vel * params.dt
    upper = jnp.stack([params.arena_size, params.arena_size, params.ceiling])
    clamped = jnp.clip(raw, 0.0, upper)
    moved_back = clamped != raw
    # The ground is a crash, not a wall: only x, y and the ceiling count as geofence contacts.
    wall = moved_back.at[:, 2].set(raw[:, 2] > params.ceiling)
    return Motion(
        pos=clamped,
        vel=jnp.where(moved_back, 0.0, vel),
        below_ground=raw[:, 2] <= 0.0,
        fence=jnp.any(wall, axis=-1),
    )


def closest_approach(p0: jax.Array, p1: jax.Array) -> jax.Array:
    """Distance from the origin to the segment p0 -> p1 (..., 3); the minimum over a step."""
    d = p1 - p0
    s = jnp.clip(-jnp.sum(p0 * d, -1) / (jnp.sum(d * d, -1) + 1e-9), 0.0, 1.0)
    closest = p0 + s[..., None] * d
    return jnp.sqrt(jnp.sum(closest * closest, -1) + 1e-12)
