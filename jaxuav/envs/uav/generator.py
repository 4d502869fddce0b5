"""Random scenarios, valid by construction.

Layout (x is the flight direction): UAVs start in a band near x = 0 (the base), targets lie in a
band near x = arena_size, and the cylinders stand in the band between them. The bands do not
overlap for the default ranges (start x <= 30 < 55 - 18 <= obstacle edge, obstacle edge
<= 145 + 18 < 170 <= target x), so no start or target is ever inside an obstacle; `validate`
checks this for other ranges.

Starts and targets sit in N lanes across y, one per UAV, each jittered inside its lane, so two
starts are at least `lane_width - 2 * jitter` apart.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuav.envs.uav.types import EnvParams, EnvState


def _lanes(u: jax.Array, params: EnvParams) -> jax.Array:
    """(num,) y coordinates from uniforms u (num,): one jittered point per lane across y."""
    num = u.shape[0]
    width = params.arena_size - 2.0 * params.lane_margin
    lane = width / num
    centres = params.lane_margin + lane * (jnp.arange(num) + 0.5)
    return centres + (u - 0.5) * 0.6 * lane


def _scale(u: jax.Array, bounds: tuple) -> jax.Array:
    return bounds[0] + u * (bounds[1] - bounds[0])


def _uniform16(key: jax.Array, count: int) -> jax.Array:
    """(count,) uniforms in [0, 1) with 16-bit resolution (3 mm over 200 m), two per 32-bit
    draw: the reset runs on every step under auto-reset, and the PRNG is most of its cost."""
    bits = jax.random.bits(key, ((count + 1) // 2,), jnp.uint32)
    halves = jnp.stack([bits >> 16, bits & 0xFFFF], -1).reshape(-1)[:count]
    return (halves.astype(jnp.float32) + 0.5) / 65536.0


def generate(key: jax.Array, params: EnvParams, num_uavs: int, num_obstacles: int,
             grid_size: int, num_intruders: int = 0) -> EnvState:
    """A fresh episode: starts, one target per UAV, cylinders (the intruders last); nothing
    covered yet."""
    n, m = num_uavs, num_obstacles
    # One draw for the whole layout: on CPU each separate PRNG call costs a small loop of
    # its own, and a reset runs on every step under auto-reset.
    u = _uniform16(key, 6 * n + 4 * m)
    un, um = u[:6 * n].reshape(6, n), u[6 * n:].reshape(4, m)
    start = jnp.stack([_scale(un[0], params.start_x), _lanes(un[1], params),
                       _scale(un[2], params.start_z)], axis=-1)
    target = jnp.stack([_scale(un[3], params.target_x), _lanes(un[4], params),
                        _scale(un[5], params.target_z)], axis=-1)
    obstacles = jnp.stack([
        _scale(um[0], params.obstacle_x),
        _scale(um[1], (params.lane_margin, params.arena_size - params.lane_margin)),
        _scale(um[2], params.obstacle_radius),
        _scale(um[3], params.obstacle_height),
    ], axis=-1)
    intruder_vel = None
    if num_intruders:  # their own draw, so the rest of the scenario is that of the static world
        intruders, intruder_vel = _intruders(jax.random.fold_in(key, 1), params, num_intruders)
        obstacles = jnp.concatenate([obstacles, intruders], 0)
    return EnvState(
        pos=start,
        vel=jnp.zeros((n, 3)),
        target=target,
        start=start,
        arrived=jnp.zeros((n,), bool),
        crashed=jnp.zeros((n,), bool),
        obstacles=obstacles,
        covered=jnp.zeros((grid_size, grid_size), bool),
        t=jnp.zeros((), jnp.int32),
        intruder_vel=intruder_vel,
    )


def _intruders(key: jax.Array, params: EnvParams, count: int) -> tuple[jax.Array, jax.Array]:
    """(count, 4) cylinders anywhere in the intruder band, and (count, 2) m/s velocities: a
    speed in intruder_speed along a heading within intruder_heading degrees of +y or -y."""
    u = _uniform16(key, 7 * count).reshape(7, count)
    spread = jnp.deg2rad(params.intruder_heading) * (2.0 * u[4] - 1.0)
    heading = jnp.where(u[5] < 0.5, 0.5 * jnp.pi, -0.5 * jnp.pi) + spread
    speed = _scale(u[3], params.intruder_speed)
    cylinders = jnp.stack([_scale(u[0], params.intruder_x),
                           _scale(u[1], (0.0, params.arena_size)),
                           _scale(u[2], params.intruder_radius),
                           _scale(u[6], params.intruder_height)], -1)
    return cylinders, speed[:, None] * jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1)


def move_intruders(obstacles: jax.Array, velocity: jax.Array, params: EnvParams
                   ) -> tuple[jax.Array, jax.Array]:
    """One step of the intruders, obstacles[-I:] (I, 4) at velocity (I, 2) m/s: constant
    velocity, reflected at the ends of intruder_x and at y = 0 and y = arena_size (a bounce
    within the step is folded back, so an intruder never leaves its band). Returns the new
    (I, 4) and (I, 2)."""
    lo = jnp.stack([params.intruder_x[0], 0.0])
    hi = jnp.stack([params.intruder_x[1], params.arena_size])
    xy = obstacles[:, :2] + velocity * params.dt
    below, above = xy < lo, xy > hi
    xy = jnp.where(below, 2.0 * lo - xy, jnp.where(above, 2.0 * hi - xy, xy))
    velocity = jnp.where(below | above, -velocity, velocity)
    return obstacles.at[:, :2].set(xy), velocity


def obstacle_clearance(p0: jax.Array, p1: jax.Array, obstacles: jax.Array, margin: float
                       ) -> jax.Array:
    """(N, M) m: horizontal gap between the step p0 -> p1 (N, 3) and each cylinder (M, 4)
    grown by margin, at the point of the step closest to the cylinder's axis; inf where the
    UAV is above the cylinder's top there. Negative means the step passes through it, so a fast
    UAV cannot cut through a corner between two steps."""
    # Components as separate (N, M) arrays: XLA:CPU vectorises these better than a trailing
    # axis of size 2.
    ax = p0[:, 0:1] - obstacles[None, :, 0]
    ay = p0[:, 1:2] - obstacles[None, :, 1]
    dx, dy, dz = (p1 - p0)[:, 0:1], (p1 - p0)[:, 1:2], (p1 - p0)[:, 2:3]  # (N, 1)
    s = jnp.clip(-(ax * dx + ay * dy) / (dx * dx + dy * dy + 1e-9), 0.0, 1.0)  # (N, M)
    cx, cy = ax + s * dx, ay + s * dy
    gap = jnp.sqrt(cx * cx + cy * cy + 1e-12) - obstacles[None, :, 2] - margin
    z = p0[:, 2:3] + s * dz
    return jnp.where(z < obstacles[None, :, 3], gap, jnp.inf)


def moving_clearance(p0: jax.Array, p1: jax.Array, before: jax.Array, after: jax.Array,
                     margin: float) -> jax.Array:
    """(N, I) m: `obstacle_clearance` for cylinders that move from before (I, 4) to after
    (I, 4) during the step, taken in each cylinder's frame (the UAV's step relative to its
    axis, which moves in a straight line over the step)."""
    ax = p0[:, 0:1] - before[None, :, 0]
    ay = p0[:, 1:2] - before[None, :, 1]
    dx = p1[:, 0:1] - after[None, :, 0] - ax  # (N, I): the relative displacement
    dy = p1[:, 1:2] - after[None, :, 1] - ay
    dz = (p1 - p0)[:, 2:3]
    s = jnp.clip(-(ax * dx + ay * dy) / (dx * dx + dy * dy + 1e-9), 0.0, 1.0)
    cx, cy = ax + s * dx, ay + s * dy
    gap = jnp.sqrt(cx * cx + cy * cy + 1e-12) - before[None, :, 2] - margin
    z = p0[:, 2:3] + s * dz
    return jnp.where(z < before[None, :, 3], gap, jnp.inf)
