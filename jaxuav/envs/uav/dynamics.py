"""Point-mass flight with acceleration and speed limits, the geofence, and action sanitising."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxuav.envs.uav.types import EnvParams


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


def dot(a: jax.Array, b: jax.Array) -> jax.Array:
    """(...): sum of a * b over the last axis (a few coordinates), written as explicit adds.

    jaxlib 0.10.2's XLA:CPU handed every float reduction to its YNNPACK library, slow over an
    axis of 2 or 3 (the env's step ran 1.6M UAV-steps/s with such reductions against 2.0M with
    fused adds at 4,096 envs x 4 UAVs). 0.10.1, the release jaxuav now runs on, has no such
    offload: there the two spellings are within about 15% of each other, adds ahead at 256 envs,
    reductions ahead at 4,096, noise at 16 (the training size; benchmarks/RESULTS.md).
    """
    out = a[..., 0] * b[..., 0]
    for k in range(1, a.shape[-1]):
        out = out + a[..., k] * b[..., k]
    return out


def norm(v: jax.Array, eps: float = 0.0) -> jax.Array:
    """(...): Euclidean norm over the last axis, sqrt(|v|^2 + eps)."""
    return jnp.sqrt(dot(v, v) + eps)


def limit_speed(vel: jax.Array, params: EnvParams) -> jax.Array:
    """Clip horizontal speed (norm of vx, vy) and vertical speed |vz| to their limits."""
    h_speed = norm(vel[:, :2], 1e-12)[:, None]
    scale = jnp.minimum(1.0, params.max_speed_h / h_speed)
    vz = jnp.clip(vel[:, 2:], -params.max_speed_v, params.max_speed_v)
    return jnp.concatenate([vel[:, :2] * scale, vz], axis=-1)


class Motion(NamedTuple):
    """Result of one integration step for N UAVs."""

    pos: jax.Array  # (N, 3) m, inside the arena box (ground z = 0 included)
    vel: jax.Array  # (N, 3) m/s, zero along any axis the geofence stopped
    below_ground: jax.Array  # (N,) bool: the unclamped position had z <= 0
    fence: jax.Array  # (N,) bool: pushed back by a side wall or the ceiling
    # (N,) bool: the vehicle was lost (a vehicle model's own crash causes, e.g. a flip); None
    # for the point mass, which has none.
    lost: jax.Array | None = None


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
    s = jnp.clip(-dot(p0, d) / (dot(d, d) + 1e-9), 0.0, 1.0)
    return norm(p0 + s[..., None] * d, 1e-12)
