"""The three team-reward components and their weighted sum (paper eq. 10)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxuav.envs.uav.types import EnvParams


class StepEvents(NamedTuple):
    """What happened to the N UAVs in one step (all (N,) unless noted)."""

    was_flying: jax.Array  # bool, in play at the start of the step
    arrived: jax.Array  # bool, arrived this step
    crashed: jax.Array  # bool, crashed this step
    fence: jax.Array  # bool, pushed back by the geofence this step
    progress: jax.Array  # m, decrease of the distance to the own target (0 if not flying)
    separation: jax.Array  # (N, N) m, pairwise distances after the step
    obstacle_gap: jax.Array  # (N, M) m, horizontal gap of the step to each obstacle the UAV is
    #                          below the top of (inf for obstacles it is above)
    new_cells: jax.Array  # () int, cells covered for the first time this step


def components(ev: StepEvents, params: EnvParams, num_cells: int) -> jax.Array:
    """(3,) float32: r_time, r_safety, r_coverage, each a mean over the N UAVs (see UAVEnv)."""
    n = ev.was_flying.shape[0]
    flying = ev.was_flying.astype(jnp.float32)
    # Progress toward the target is the time objective's shaping (it pays for getting there)
    # where progress_in_time; by default it is counted in r_safety, as it always was.
    progress = params.progress_scale * jnp.sum(ev.progress)
    progress_time = jnp.where(params.progress_in_time, progress, 0.0)
    r_time = (jnp.sum(-params.time_cost * flying + params.arrival_bonus * ev.arrived)
              + progress_time) / n

    pair = ev.was_flying[:, None] & ev.was_flying[None, :] & ~jnp.eye(n, dtype=bool)
    closeness = jnp.clip(1.0 - ev.separation / params.safe_distance, 0.0, 1.0)
    crowding = 0.5 * jnp.sum(jnp.where(pair, closeness, 0.0))  # each unordered pair once
    near = jnp.clip(1.0 - ev.obstacle_gap / params.obstacle_safe_distance, 0.0, 1.0)
    near_obstacles = jnp.sum(jnp.where(ev.was_flying[:, None], near, 0.0))
    r_safety = (progress - progress_time
                - params.separation_penalty * crowding
                - params.obstacle_penalty * near_obstacles
                - params.crash_penalty * jnp.sum(ev.crashed)
                - params.geofence_penalty * jnp.sum(ev.fence & ev.was_flying)) / n

    r_coverage = ev.new_cells / num_cells
    return jnp.stack([r_time, r_safety, r_coverage]).astype(jnp.float32)


def weighted(parts: jax.Array, params: EnvParams) -> jax.Array:
    """alpha * r_time + beta * r_safety + gamma * r_coverage; parts (..., 3)."""
    return parts @ params.reward_weights.astype(parts.dtype)
