"""Partial observability: what each UAV sees, and the centralised critic's global state."""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxuav.envs.uav import coverage
from jaxuav.envs.uav.dynamics import dot, norm
from jaxuav.envs.uav.obs_layout import NeighbourSlot, ObsBlocks, ObsLayout, ObstacleSlot
from jaxuav.envs.uav.types import EnvParams, EnvState


def range_rays(state: EnvState, params: EnvParams, num_rays: int) -> jax.Array:
    """(N, R) horizontal range sensor: free distance / sensing radius along R headings.

    Ray k points along the world-frame heading 2 pi k / R (ray 0 along +x, counter-clockwise)
    from the UAV's position at its altitude. It stops at the first cylinder the UAV is below the
    top of (radius grown by uav_radius, so 0 means touching), or at a side wall of the arena,
    and reads 1 when nothing is within the sensing radius. Unlike the obstacle slots it sees
    every obstacle, so overlapping cylinders leave no gap unseen.
    """
    if num_rays == 0:
        return jnp.zeros((state.pos.shape[0], 0))
    # The headings as constants of the program (numpy, float32): computed with jnp they were
    # a loop input, and XLA evaluated cos and sin for every (UAV, obstacle, ray) element of the
    # fused ray kernel, in scalar code.
    angle = 2.0 * np.pi * np.arange(num_rays) / num_rays
    cos, sin = np.cos(angle).astype(np.float32), np.sin(angle).astype(np.float32)  # (R,)
    xy, z = state.pos[:, :2], state.pos[:, 2]
    rel = xy[:, None, :] - state.obstacles[None, :, :2]  # (N, M, 2), UAV relative to the axis
    radius = state.obstacles[None, :, 2] + params.uav_radius
    tall = z[:, None] < state.obstacles[None, :, 3]  # (N, M): can be hit at this altitude
    # Ray p + s u meets the circle |p + s u - c| = r at s = -b -+ sqrt(b^2 - c2). (Broadcast
    # products, not an einsum: a contraction over 2 became a slow dot on CPU, 3x the time.)
    b = rel[..., 0:1] * cos + rel[..., 1:2] * sin  # (N, M, R)
    c2 = (dot(rel, rel) - radius * radius)[..., None]  # < 0: inside the footprint
    disc = b * b - c2
    entry = -b - jnp.sqrt(jnp.maximum(disc, 0.0))
    hit = tall[..., None] & (disc >= 0.0) & (entry >= 0.0)
    obstacle = jnp.where(tall[..., None] & (c2 < 0.0), 0.0, jnp.where(hit, entry, jnp.inf))
    # Side walls: the distance along u to x = 0 or S, and to y = 0 or S.
    heading = np.stack([cos, sin], -1)  # (R, 2)
    along = np.abs(heading) > 1e-6  # the ray moves along this axis
    safe = np.where(along, heading, np.float32(1.0))
    wall = jnp.where(heading[None] > 0, params.arena_size - xy[:, None, :], -xy[:, None, :])
    wall = jnp.where(along[None], wall / safe[None], jnp.inf)
    wall = jnp.minimum(wall[..., 0], wall[..., 1])
    # The nearest obstacle as a chain of elementwise minima, not a reduction (see dynamics.dot).
    free = functools.reduce(jnp.minimum, [obstacle[:, m] for m in range(obstacle.shape[1])],
                            wall)  # (N, R)
    return jnp.clip(free / params.sensing_radius, 0.0, 1.0)


def _nearest(dist: jax.Array, visible: jax.Array, k: int) -> tuple[jax.Array, jax.Array]:
    """Indices (N, k) of the k nearest visible items per row of dist (N, C), and their mask.

    Rows with fewer than k visible items get masked slots (index 0, mask False). k passes of
    argmin: for the handful of slots observed this is much faster on CPU than lax.top_k.
    """
    score = jnp.where(visible, dist, jnp.inf)
    if k == 0:
        return jnp.zeros((score.shape[0], 0), jnp.int32), jnp.zeros((score.shape[0], 0), bool)
    columns = jnp.arange(score.shape[1])
    idx, mask = [], []
    for _ in range(k):
        best = jnp.argmin(score, axis=1) if score.shape[1] else jnp.zeros(score.shape[0], int)
        found = jnp.isfinite(jnp.min(score, axis=1, initial=jnp.inf))
        idx.append(jnp.where(found, best, 0))
        mask.append(found)
        score = jnp.where(columns[None, :] == best[:, None], jnp.inf, score)
    return jnp.stack(idx, 1).astype(jnp.int32), jnp.stack(mask, 1)


def _take(values: jax.Array, idx: jax.Array, mask: jax.Array) -> jax.Array:
    """values (N, C, ...) gathered at idx (N, k) -> (N, k, ...), zero where masked."""
    if values.shape[1] == 0:
        values = jnp.zeros((values.shape[0], 1) + values.shape[2:], values.dtype)
    trailing = (None,) * (values.ndim - 2)
    out = jnp.take_along_axis(values, idx[(...,) + trailing], axis=1)
    return jnp.where(mask[(...,) + trailing], out, 0.0)


class Faults(NamedTuple):
    """One step's sensor faults for N UAVs (see EnvParams): additive Gaussian noise in SI units
    and the returns dropped. M counts the intruders too."""

    own_pos: jax.Array  # (N, 3) m
    own_vel: jax.Array  # (N, 3) m/s
    nb_pos: jax.Array  # (N, K, 3) m
    nb_vel: jax.Array  # (N, K, 3) m/s
    ob_pos: jax.Array  # (N, M, 2) m, on every obstacle's axis as this UAV sees it
    ob_vel: jax.Array  # (N, L, 2) m/s
    ray: jax.Array  # (N, R) m
    nb_drop: jax.Array  # (N, K) bool
    ob_drop: jax.Array  # (N, L) bool
    ray_drop: jax.Array  # (N, R) bool


# The sensor-fault fields of EnvParams, in Faults' order: standard deviations, probabilities.
NOISE_FIELDS = ("noise_own_pos", "noise_own_vel", "noise_neighbour_pos", "noise_neighbour_vel",
                "noise_obstacle_pos", "noise_obstacle_vel", "noise_ray")
DROPOUT_FIELDS = ("dropout_neighbour", "dropout_obstacle", "dropout_ray")


def faults_on(params: EnvParams) -> jax.Array:
    """() bool: any sensor noise or dropout is set."""
    return functools.reduce(jnp.logical_or, [jnp.asarray(getattr(params, k)) > 0
                                             for k in NOISE_FIELDS + DROPOUT_FIELDS])


def draw_faults(key: jax.Array, params: EnvParams, n: int, m: int, layout: ObsLayout) -> Faults:
    """One step's faults: every noise and dropout independent, per UAV and entry. (One normal
    and one uniform draw for them all: on CPU each PRNG call is a loop of its own.)"""
    k_noise, k_drop = jax.random.split(key)
    noise_shapes, drop_shapes = _fault_shapes(n, m, layout)
    normal = _pieces(jax.random.normal(k_noise, (sum(map(math.prod, noise_shapes)),)),
                     noise_shapes)
    uniform = _pieces(jax.random.uniform(k_drop, (sum(map(math.prod, drop_shapes)),)),
                      drop_shapes)
    return Faults(*[getattr(params, name) * z for name, z in zip(NOISE_FIELDS, normal)],
                  *[u < getattr(params, name) for name, u in zip(DROPOUT_FIELDS, uniform)])


def no_faults(n: int, m: int, layout: ObsLayout) -> Faults:
    """Faults that change nothing (zero noise, nothing dropped)."""
    noise_shapes, drop_shapes = _fault_shapes(n, m, layout)
    return Faults(*[jnp.zeros(s) for s in noise_shapes],
                  *[jnp.zeros(s, bool) for s in drop_shapes])


def _fault_shapes(n: int, m: int, layout: ObsLayout) -> tuple[list, list]:
    """The shapes of `Faults`' noise fields and of its dropout fields, in field order."""
    k, l_, r = layout.num_neighbours, layout.num_obstacles_observed, layout.num_rays
    return ([(n, 3), (n, 3), (n, k, 3), (n, k, 3), (n, m, 2), (n, l_, 2), (n, r)],
            [(n, k), (n, l_), (n, r)])


def _pieces(flat: jax.Array, shapes: list) -> list[jax.Array]:
    """flat (sum of sizes,) cut into consecutive arrays of the given shapes."""
    out, start = [], 0
    for shape in shapes:
        out.append(flat[start:start + math.prod(shape)].reshape(shape))
        start += math.prod(shape)
    return out


def observe(state: EnvState, params: EnvParams, layout: ObsLayout) -> jax.Array:
    """(N, layout.size) float32 local observations as sensed now (the delay is the env's).

    An env without sensor faults (state.sensor_key None) observes exactly as it always has.
    With them, this step's faults are drawn from the episode's sensor key folded with the step
    count, so the same state always gives the same observation (the critic's global state and
    the safety filter see what the actors see); with every fault of params off they are zero
    and the observation equals the fault-free one.
    """
    if state.sensor_key is None:
        return _sense(state, params, layout, None)
    n, m = state.pos.shape[0], state.obstacles.shape[0]

    def draw():
        key = jax.random.fold_in(jax.random.wrap_key_data(state.sensor_key), state.t)
        return draw_faults(key, params, n, m, layout)

    # Only the draws are conditional: the observation is computed once either way.
    faults = jax.lax.cond(faults_on(params), draw, lambda: no_faults(n, m, layout))
    return _sense(state, params, layout, faults)


def _sense(state: EnvState, params: EnvParams, layout: ObsLayout, faults: Faults | None
           ) -> jax.Array:
    """The observation; see UAVEnv's docstring for every entry. faults None: fault-free."""
    n = state.pos.shape[0]
    half_arena = params.arena_size / 2.0
    pos_scale = jnp.stack([half_arena, half_arena, params.ceiling / 2.0])
    vel_scale = jnp.stack([params.max_speed_h, params.max_speed_h, params.max_speed_v])
    flying = state.flying
    own_pos, own_vel = state.pos, state.vel
    if faults is not None:
        own_pos, own_vel = own_pos + faults.own_pos, own_vel + faults.own_vel

    to_target = state.target - own_pos
    target_dist = norm(to_target, 1e-9)[:, None]

    # Other UAVs: only flying ones within the sensing radius, nearest first.
    rel = state.pos[None, :, :] - state.pos[:, None, :]  # (N, N, 3): j relative to i
    dist = norm(rel, 1e-9)
    visible = flying[None, :] & ~jnp.eye(n, dtype=bool) & (dist < params.sensing_radius)
    idx, mask = _nearest(dist, visible, layout.num_neighbours)
    # (Scaled before the gather, as always: the fault-free branch is today's arithmetic.)
    nb_pos = _take(rel / params.sensing_radius, idx, mask)
    nb_vel = _take((state.vel[None, :, :] - state.vel[:, None, :]) / params.max_speed_h, idx,
                   mask)
    if faults is not None:
        nb_pos = nb_pos + faults.nb_pos / params.sensing_radius
        nb_vel = nb_vel + faults.nb_vel / params.max_speed_h
    neighbours = NeighbourSlot(rel_pos=nb_pos, rel_vel=nb_vel,
                               visible=mask.astype(jnp.float32),
                               missing=jnp.zeros(mask.shape + layout.neighbour_shapes.missing))
    if faults is not None:
        neighbours = _drop(neighbours, faults.nb_drop)

    # Obstacles: horizontal vector to the nearest point of each cylinder's surface.
    centre = state.obstacles[None, :, :2] - state.pos[:, None, :2]  # (N, M, 2)
    if faults is not None:
        centre = centre + faults.ob_pos
    centre_dist = norm(centre, 1e-9)
    radius = jnp.broadcast_to(state.obstacles[None, :, 2], centre_dist.shape)
    surface = centre_dist - radius  # (N, M) m, negative inside
    above = state.obstacles[None, :, 3] - state.pos[:, None, 2]
    in_range = surface < params.sensing_radius
    # Slots go to the obstacles that can be hit first: an obstacle whose top is more than
    # overfly_margin below the UAV ranks after every taller one (it is still visible, and
    # still listed if slots remain), so low buildings flown over never hide a tall one ahead.
    rank = surface + jnp.where(above < -params.overfly_margin, 2.0 * params.sensing_radius, 0.0)
    o_idx, o_mask = _nearest(rank, in_range, layout.num_obstacles_observed)
    slot_shape = o_mask.shape
    if layout.obstacle_velocity:
        velocity = jnp.broadcast_to(obstacle_velocity(state)[None], (n,) + centre.shape[1:])
        velocity = _take(velocity, o_idx, o_mask)
        if faults is not None:
            velocity = velocity + faults.ob_vel
        velocity = velocity / params.max_speed_h
    else:
        velocity = jnp.zeros(slot_shape + (0,))
    obstacles = ObstacleSlot(
        to_surface=_take(centre / centre_dist[..., None] * surface[..., None]
                         / params.sensing_radius, o_idx, o_mask),
        surface=_take(surface / params.sensing_radius, o_idx, o_mask),
        above=_take(above / params.ceiling, o_idx, o_mask),
        radius=_take(radius / params.sensing_radius, o_idx, o_mask),
        visible=o_mask.astype(jnp.float32),
        velocity=velocity,
        missing=jnp.zeros(slot_shape + layout.obstacle_shapes.missing))
    if faults is not None:
        obstacles = _drop(obstacles, faults.ob_drop)

    rays = range_rays(state, params, layout.num_rays)
    ray_missing = jnp.zeros((n, layout.shapes.ray_missing[0]))
    if faults is not None:
        rays = jnp.clip(rays + faults.ray / params.sensing_radius, 0.0, 1.0)
        rays = jnp.where(faults.ray_drop, 0.0, rays)
        if layout.sensor_faults:
            ray_missing = faults.ray_drop.astype(jnp.float32)

    return layout.encode(ObsBlocks(
        position=own_pos / pos_scale - 1.0,
        velocity=own_vel / vel_scale,
        target_vector=to_target / pos_scale,
        target_direction=to_target / target_dist,
        target_distance=target_dist[:, 0] / params.arena_size,
        time_left=jnp.broadcast_to(1.0 - state.t / params.max_steps, (n,)),
        neighbours=layout.encode_slots(neighbours),
        obstacles=layout.encode_slots(obstacles),
        patch=coverage.patch(state.covered, state.pos, params, layout.patch_half),
        rays=rays,
        ray_missing=ray_missing,
    ))


def _drop(slots, dropped: jax.Array):
    """Slots (fields (N, S, ...)) with the dropped (N, S) ones zeroed and, where the layout
    carries the flag, marked missing."""
    def zero(x):
        return jnp.where(dropped.reshape(dropped.shape + (1,) * (x.ndim - 2)), 0.0, x)

    out = type(slots)(*(zero(x) for x in slots))
    missing = jnp.broadcast_to(dropped[..., None], slots.missing.shape).astype(jnp.float32)
    return out._replace(missing=missing)


def obstacle_velocity(state: EnvState) -> jax.Array:
    """(M + I, 2) m/s, horizontal velocity of every obstacle: 0 for the buildings."""
    if state.intruder_vel is None:
        return jnp.zeros((state.obstacles.shape[0], 2))
    m = state.obstacles.shape[0] - state.intruder_vel.shape[0]
    return jnp.concatenate([jnp.zeros((m, 2)), state.intruder_vel], 0)


def global_state_from_obs(obs: jax.Array, state: EnvState) -> jax.Array:
    """(N, N * (obs_size + 2) + N): every UAV's observation and status (arrived, crashed),
    the same for all rows, followed by the row's agent id as a one-hot vector."""
    n = obs.shape[0]
    status = jnp.stack([state.arrived, state.crashed], -1).astype(jnp.float32)
    joint = jnp.concatenate([obs, status], -1).reshape(-1)
    return jnp.concatenate([jnp.broadcast_to(joint, (n, joint.shape[0])),
                            jnp.eye(n, dtype=jnp.float32)], -1)
