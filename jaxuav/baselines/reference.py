"""A non-learning reference controller (and a uniform random policy) for `UAVEnv`.

The controller is a rule on each UAV's own observation only (no shared state, no map, no memory):
pick a free heading toward the target by casting rays against the visible obstacles, climb over
the low ones, keep away from the other UAVs, and track the resulting desired velocity with a
proportional velocity loop. It is the yardstick a learned policy should approach.

Rule, per UAV, in SI units (m, m/s, m/s^2), with the constants of `ReferenceConfig`
(v_h = 12 m/s and v_v = 4 m/s are the env's speed limits; obstacle slots give each cylinder's
centre, radius and height relative to the UAV):
  1. Altitude. The desired altitude z_des is the cruise altitude (above the camera footprint's
     cap, so full coverage, and above many obstacles) while far from the target, the target's
     altitude within descent_distance of it (horizontally), and at least top + clearance for
     an obstacle the UAV is over or that blocks the straight line to the target, if that is
     below the ceiling minus ceiling_margin. Vertical speed: climb_gain * (z_des - z), at most
     v_v; full climb below altitude_floor.
  2. Heading. The altitude at which the UAV reaches an obstacle is predicted from z_des,
     climbing at planned_climb * v_v (sinking at v_v); the obstacle blocks if its top is above
     that altitude minus clearance / 2. Each of num_headings horizontal rays (a fan that
     contains the exact target direction) is cast against the blocking cylinders grown by
     obstacle_margin and the side walls moved in by wall_margin: f = free distance, at most
     lookahead. The UAV takes the ray with the best
         score = heading_clear_weight * min(f, need) / need + cos(angle to target)
                 + heading_inertia * cos(angle to current velocity) * speed_h / v_h,
     need = min(horizontal distance to target, lookahead), at the speed
         min(v_h, approach_gain * d_h, sqrt(2 braking_accel min(f, f_now)), blind, descent)
     where f_now is the free distance along the current velocity (the turn takes time),
     blind = max(sqrt(2 braking_accel (s_L - obstacle_margin)), crawl_speed), since an
     obstacle outside the L slots is at least as far as the last slot's surface s_L, and
     descent = v_v d_h / |z_target - z| within descent_distance, so the descent keeps up.
  3. Other UAVs: a push separation_push * (separation_distance - d) away from each visible UAV
     closer than separation_distance (3D).
  4. Safety net on the actual altitude, applied last so nothing overrides it: for each obstacle
     whose top is less than safety_clearance below the UAV, the desired speed toward its
     surface is capped at sqrt(2 braking_accel (s - keep_out)) (s the distance to the surface)
     and the removed speed turned along the surface; inside keep_out a radial push
     obstacle_push (keep_out - s) is added.
  5. Velocity loop: action = (v_des - v) * velocity_gain / (max_accel * dt), saturated to
     [-1, 1] (the horizontal part as a vector, so that it keeps its direction);
     velocity_gain = 1 would reach v_des in one step if unclipped (a P loop on the velocity,
     i.e. a PD law on the position around the moving set-point).

Moving obstacles (intruders, in worlds that have them) are taken where they are now by the
heading rays of step 2, and in their own frame by the safety net of step 4: the closing speed
it caps is the UAV's velocity relative to the intruder's observed velocity.

Being memoryless, the rule can circle in a dead end between overlapping cylinders; that, not
crashing, is what most of its rare failures are.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct
from jax.tree_util import Partial

from jaxuav.envs.uav.obs_layout import ObsLayout, decode_obs
from jaxuav.envs.uav.types import EnvParams
from jaxuav.program_store import named


DEFAULT_LAYOUT = ObsLayout(3, 3, 2, 16)  # UAV-v0's


@struct.dataclass
class ReferenceConfig:
    """Constants of the reference rule (SI units); a pytree, so they can be swept under vmap."""

    cruise_altitude: float = 40.0  # m: full camera footprint (cap 15 m), over the low obstacles
    descent_distance: float = 40.0  # m, horizontal distance at which to head for the target's z
    clearance: float = 5.0  # m above an obstacle's top to plan for
    climb_gain: float = 0.5  # 1/s: vertical speed = gain * altitude error, up to v_v
    planned_climb: float = 0.7  # fraction of v_v counted on when predicting the altitude
    altitude_floor: float = 3.0  # m, full climb below (the targets are at 5 m or more)
    ceiling_margin: float = 3.0  # m kept below the ceiling
    num_headings: int = struct.field(pytree_node=False, default=32)  # rays in the fan
    lookahead: float = 50.0  # m, ray length (the sensing radius)
    obstacle_margin: float = 2.5  # m added to obstacle radii for the rays
    wall_margin: float = 5.0  # m from the side walls for the rays
    heading_clear_weight: float = 3.0  # score of a clear ray relative to facing the target
    heading_inertia: float = 0.6  # score for keeping the current heading, at full speed
    approach_gain: float = 0.6  # 1/s: horizontal speed = gain * distance, up to v_h
    braking_accel: float = 2.0  # m/s^2 assumed for stopping (< max_accel = 4)
    crawl_speed: float = 4.0  # m/s allowed however close the last obstacle slot is
    safety_clearance: float = 1.5  # m: the safety net acts on obstacles taller than z - this
    keep_out: float = 2.0  # m from an obstacle surface where the radial push starts
    obstacle_push: float = 2.0  # 1/s, radial push per metre inside keep_out
    separation_distance: float = 12.0  # m between UAVs where the push starts
    separation_push: float = 1.0  # 1/s, push per metre inside separation_distance
    velocity_gain: float = 0.8  # fraction of the velocity error corrected per step


def _norm(v: jax.Array) -> jax.Array:
    return jnp.sqrt(jnp.sum(v * v, -1) + 1e-9)


def _unit(v: jax.Array) -> jax.Array:
    return v / _norm(v)[..., None]


def _perp(v: jax.Array) -> jax.Array:
    """(..., 2) vectors rotated by +90 degrees."""
    return jnp.stack([-v[..., 1], v[..., 0]], -1)


def _ray_hits(rays: jax.Array, centres: jax.Array, radii: jax.Array, lookahead: float
              ) -> jax.Array:
    """(..., D, L) m along each ray (..., D, 2) from the UAV to each circle, lookahead if missed.

    centres (..., L, 2) relative to the UAV, radii (..., L). From inside a circle, a ray is
    blocked at 0 m if it points toward the centre, free otherwise.
    """
    b = jnp.einsum("...dk,...lk->...dl", rays, centres)  # projection of the centres on the rays
    inside = (jnp.sum(centres * centres, -1) - radii ** 2)[..., None, :]  # < 0 inside
    disc = b ** 2 - inside
    entry = b - jnp.sqrt(jnp.maximum(disc, 0.0))
    hit = jnp.where(inside < 0, b > 0, (disc >= 0) & (entry > 0))
    return jnp.where(hit, jnp.clip(entry, 0.0, lookahead), lookahead)


def _free_distance(rays: jax.Array, centres: jax.Array, radii: jax.Array, blocking: jax.Array,
                   lookahead: float) -> jax.Array:
    """(..., D) m free along each ray (..., D, 2) among the blocking (..., L) circles."""
    hits = jnp.where(blocking[..., None, :], _ray_hits(rays, centres, radii, lookahead), lookahead)
    return jnp.min(hits, -1, initial=lookahead)


def _wall_distance(pos_h: jax.Array, rays: jax.Array, lo: float, hi: jax.Array) -> jax.Array:
    """(..., D) m along each ray (..., D, 2) from pos_h (..., 2) to the square [lo, hi]^2."""
    p = pos_h[..., None, :]
    to_wall = jnp.where(rays > 0, (hi - p) / jnp.maximum(rays, 1e-6),
                        (p - lo) / jnp.maximum(-rays, 1e-6))
    return jnp.maximum(jnp.min(to_wall, -1), 0.0)


def reference_action(obs: jax.Array, params: EnvParams, layout: ObsLayout = DEFAULT_LAYOUT,
                     config: ReferenceConfig = ReferenceConfig()) -> jax.Array:
    """Reference actions (N, 3) in [-1, 1] from local observations obs (N, obs_size).

    layout: the env's `obs_layout` (it locates the slots). The rule reads only the slots, not
    the range rays. Works on any leading shape; every UAV uses only its own row. See the
    module docstring.
    """
    c = config
    num_obstacles_observed = layout.num_obstacles_observed
    o = decode_obs(obs, params, layout)
    z = o.pos[..., 2]
    vel_h = o.vel[..., :2]
    speed_h = _norm(vel_h)
    goal_h = o.to_target[..., :2]
    dist_h = _norm(goal_h)
    goal_dir = _unit(goal_h)
    target_z = z + o.to_target[..., 2]
    top = z[..., None] + o.ob_above  # (..., L) m, obstacle heights
    centres = o.ob_centre
    grown = o.ob_radius + c.obstacle_margin

    # 1. Altitude: cruise, descend near the target, climb over low obstacles in the way.
    z_max = params.ceiling - c.ceiling_margin
    z_des = jnp.where(dist_h < c.descent_distance, target_z,
                      jnp.maximum(target_z, c.cruise_altitude))
    along = _ray_hits(goal_dir[..., None, :], centres, grown, c.lookahead)[..., 0, :]  # (..., L)
    in_way = o.ob_visible & (along < jnp.minimum(dist_h[..., None], c.lookahead))
    overfly = in_way & (top + c.clearance <= z_max)
    over = o.ob_visible & (o.ob_surface < c.obstacle_margin) & (o.ob_above < 0)
    z_des = jnp.maximum(z_des, jnp.max(jnp.where(overfly | over, top + c.clearance, 0.0), -1,
                                       initial=0.0))
    z_des = jnp.clip(z_des, c.altitude_floor, z_max)

    # 2. Heading: the best ray of a fan around the target direction.
    reach_time = jnp.maximum(o.ob_surface, 0.0) / jnp.maximum(speed_h, 3.0)[..., None]
    z_reach = z[..., None] + jnp.clip((z_des - z)[..., None], -params.max_speed_v * reach_time,
                                      c.planned_climb * params.max_speed_v * reach_time)
    blocking = o.ob_visible & (top > z_reach - 0.5 * c.clearance)
    angles = 2.0 * jnp.pi * jnp.arange(c.num_headings) / c.num_headings
    rot = jnp.stack([jnp.cos(angles), jnp.sin(angles)], -1)  # (D, 2) offsets from the goal
    rays = goal_dir[..., None, :] * rot[:, :1] + _perp(goal_dir)[..., None, :] * rot[:, 1:]
    free = jnp.minimum(_free_distance(rays, centres, grown, blocking, c.lookahead),
                       _wall_distance(o.pos[..., :2], rays, c.wall_margin,
                                      params.arena_size - c.wall_margin))
    need = jnp.clip(dist_h, 1.0, c.lookahead)[..., None]
    score = (c.heading_clear_weight * jnp.minimum(free, need) / need + rot[:, 0]
             + c.heading_inertia * jnp.einsum("...dk,...k->...d", rays, vel_h)
             / params.max_speed_h)
    best = jnp.argmax(score, -1)
    heading = jnp.take_along_axis(rays, best[..., None, None], -2)[..., 0, :]
    free_best = jnp.take_along_axis(free, best[..., None], -1)[..., 0]
    # The turn to the new heading takes time: also brake for what lies along the current motion.
    free_now = _free_distance(_unit(vel_h)[..., None, :], centres, grown, blocking,
                              c.lookahead)[..., 0]
    free_best = jnp.minimum(free_best, jnp.where(speed_h > 1.0, free_now, c.lookahead))
    wait = params.max_speed_v * dist_h / jnp.maximum(jnp.abs(target_z - z), 1e-3)
    wait = jnp.where(dist_h < c.descent_distance, wait, params.max_speed_h)
    # An obstacle not in the slots is at least as far as the last slot's surface: fly no faster
    # than stopping within that horizon allows, but keep a crawl so a crowd of slots never
    # freezes the UAV.
    horizon = (jnp.where(o.ob_visible[..., -1], o.ob_surface[..., -1] - c.obstacle_margin,
                         c.lookahead) if num_obstacles_observed else c.lookahead)
    blind = jnp.maximum(jnp.sqrt(2.0 * c.braking_accel * jnp.maximum(horizon, 0.0)),
                        c.crawl_speed)
    speed = jnp.minimum(jnp.minimum(params.max_speed_h, c.approach_gain * dist_h),
                        jnp.minimum(jnp.sqrt(2.0 * c.braking_accel * free_best),
                                    jnp.minimum(blind, jnp.maximum(wait, 1.0))))
    v_h = heading * speed[..., None]

    # 3. Other UAVs.
    nb_dist = _norm(o.nb_rel_pos)
    strength = jnp.where(o.nb_visible, c.separation_push
                         * jnp.maximum(0.0, c.separation_distance - nb_dist), 0.0)
    repel = jnp.sum(-o.nb_rel_pos / nb_dist[..., None] * strength[..., None], -2)  # (..., 3)
    v_h = v_h + repel[..., :2]

    # 4. Safety net against obstacles at the actual altitude, nearest slot last.
    away = -_unit(o.ob_centre)
    tangent = _perp(away)
    tangent = tangent * jnp.where(jnp.sum(tangent * v_h[..., None, :], -1) >= 0, 1.0, -1.0
                                  )[..., None]
    near = o.ob_visible & (o.ob_above > -c.safety_clearance)
    closing_limit = jnp.sqrt(2.0 * c.braking_accel * jnp.maximum(o.ob_surface - c.keep_out, 0.0))
    push = c.obstacle_push * jnp.maximum(0.0, c.keep_out - o.ob_surface)
    for j in reversed(range(num_obstacles_observed)):
        relative = v_h - o.ob_vel[..., j, :] if layout.obstacle_velocity else v_h
        closing = -jnp.sum(relative * away[..., j, :], -1)  # in the obstacle's frame
        excess = jnp.where(near[..., j], jnp.maximum(0.0, closing - closing_limit[..., j]), 0.0)
        radial = excess + jnp.where(near[..., j], push[..., j], 0.0)
        v_h = v_h + radial[..., None] * away[..., j, :] + excess[..., None] * tangent[..., j, :]

    v_h = v_h * jnp.minimum(1.0, params.max_speed_h / _norm(v_h))[..., None]
    v_z = c.climb_gain * (z_des - z) + repel[..., 2]
    v_z = jnp.where(z < c.altitude_floor, params.max_speed_v, v_z)
    v_z = jnp.clip(v_z, -params.max_speed_v, params.max_speed_v)

    # 5. Velocity loop.
    v_des = jnp.concatenate([v_h, v_z[..., None]], -1)
    command = (v_des - o.vel) * c.velocity_gain / (params.max_accel * params.dt)
    # Saturate the horizontal command as a vector, keeping its direction. The clip only
    # catches rounding: a compiler may divide as x * (1 / m), which can exceed 1 by an ulp.
    horizontal = command[..., :2] / jnp.maximum(1.0, jnp.max(jnp.abs(command[..., :2]), -1,
                                                             keepdims=True))
    return jnp.clip(jnp.concatenate([horizontal, command[..., 2:]], -1), -1.0, 1.0)


@functools.lru_cache(maxsize=32)
def _policy(layout: ObsLayout) -> Callable:
    """One function object per slot layout, so compiled rollouts are reused."""
    def policy(params: EnvParams, config: ReferenceConfig, key: jax.Array, obs: jax.Array):
        return reference_action(obs, params, layout, config)
    return named(policy, f"reference_policy({layout!r})")


def reference_policy(env, params: EnvParams, config: ReferenceConfig = ReferenceConfig()
                     ) -> Partial:
    """The reference rule as a policy_fn(key, obs) -> action for `env` (see jaxuav.evaluation).

    A `jax.tree_util.Partial`: params and config are traced, so changing them does not recompile
    a rollout.
    """
    return Partial(_policy(getattr(env, "unwrapped", env).obs_layout), params, config)


def random_action(key: jax.Array, obs: jax.Array, action_size: int = 3) -> jax.Array:
    """Uniform random actions (N, action_size) in [-1, 1] for obs (N, obs_size)."""
    return jax.random.uniform(key, (*obs.shape[:-1], action_size), minval=-1.0, maxval=1.0)


@functools.lru_cache(maxsize=32)
def random_policy(action_size: int) -> Callable:
    """policy_fn(key, obs) of uniform random actions for an env's action size (one function
    object per size, so rollouts of it compile once)."""
    return functools.partial(random_action, action_size=action_size)
