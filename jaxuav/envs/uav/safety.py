"""A decentralised safety filter for `UAVEnv`: each UAV corrects its own action, from its own
observation, just enough that it can still brake before every hazard it sees.

    safe_action, info = safety_filter(obs, action, params, shield, layout)

Per UAV, in SI units (decoded from the observation as the reference controller decodes it),
with v the current velocity and v' = v + max_accel * a * dt the velocity the action asks
for (the env's own dynamics, before its speed limit), every hazard at distance d along a unit
vector n (toward the hazard) gives one constraint

    n · v' <= s(d),  s(d) = -b dt + sqrt((b dt)^2 + 2 b (d - m))   for d >= m,
                     s(d) = -escape (m - d)                          for d < m,

with b = shield.braking * max_accel the deceleration counted on and m the hazard's margin:
after this step the UAV is d - n·v' dt away and still able to stop short of the margin
(a braking-envelope, discrete-time control-barrier condition). Hazards: the ground
(n = down, d = altitude), the ceiling, each visible obstacle slot the UAV is below the top of
(horizontal n to its axis, d = distance to its surface grown by uav_radius; for a moving
obstacle, an intruder, the constraint is taken in its frame: n · v' <= n · u + s(d), u its
observed velocity), the top of each
visible obstacle the UAV is above and near (n = down, d = height above its top), each range
ray that sees a taller obstacle (n = the ray, d = its free distance; rays that end at a side
wall are left out: the geofence stops a UAV there, it does not crash it, and so are dropped
rays, flagged missing), and each
visible neighbour (n toward it, d = separation, margin collision_distance + uav_margin,
assuming the neighbour keeps coming if it closes in, and not counting on it to go on
receding: n · v' <= min(n · v_neighbour, 0) + s(d)).
v' is projected onto the constraints by `iterations` sweeps of cyclic projection (each
violated constraint removes exactly its excess along its n, so an action that violates
nothing is returned unchanged), then turned back into an action and clipped to [-1, 1].

Guarantee and its limits. For one static hazard in view, with the braking authority b
available along n after the clip (b <= max_accel; the box [-1, 1]^3 gives at least max_accel
along any direction) and no disturbance larger than (1 - braking) * max_accel, the UAV never
comes closer than the margin. For one hazard moving at a constant velocity u, the same holds in
its frame, where it is static, as long as the UAV can also fly the velocity the constraint asks
for: n · v' <= n · u + s(d) needs the UAV to recede at n · u - s(d) when the hazard closes
faster than s(d), which is impossible once that exceeds the speed limit max_speed_h (an
intruder faster than the UAV, head on: only the look-ahead's sideways dodge, in time, helps),
or when the correction is more than one step's
max_accel dt from v and the hazard is already near; and it holds only while the intruder is in
an obstacle slot (a range ray sees it as a static wall). Where receding from an intruder
would run into a side wall of the arena (the intruder sweeps the ground up to the wall before
it turns), the constraint is taken along the wall instead (`_along_walls`). It cannot prevent: hazards it does
not see (outside the sensing radius, or between range rays beyond the L nearest obstacle
slots); several constraints that cannot all be met within the action box (it then brakes
as hard as the box allows, e.g. a UAV squeezed along a wall between a neighbour held in an
arena corner and others pressing behind it; in a world with intruders, where the projected
velocity would still enter an obstacle's margin within ESCAPE_HORIZON steps, as between two
intruders closing from opposite sides, the look-ahead `_escape` takes one step toward the
horizontal velocity that keeps the largest clearance, which is a search, not a guarantee); an intruder faster than the
UAV seen too late to dodge; neighbours that accelerate toward it, or two filtered UAVs that
swerve the same way; gusts beyond the bound; and the speed limit, which may rescale the
corrected velocity. Non-finite entries of the action are replaced by 0 first, as the env
does; the filter never produces a NaN. `Shielded(env, shield)` flies any policy through the filter (training and evaluation).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxuav.envs.uav.obs_layout import decode_obs
from jaxuav.envs.uav import sensing
from jaxuav.envs.uav.dynamics import sanitise_action
from jaxuav.envs.uav.obs_layout import ObsLayout
from jaxuav.env.protocol import EpisodeMetric
from jaxuav.env.wrapper import Wrapper
from jaxuav.envs.uav.types import EnvParams

CAUSES = ("ground", "ceiling", "obstacle", "top", "ray", "uav")


@struct.dataclass
class ShieldParams:
    """The filter's constants (SI units); a pytree, so they can change without recompiling."""

    braking: float = 0.5  # fraction of the env's max_accel counted on to brake, in (0, 1]
    ground_margin: float = 2.0  # m kept above the ground
    ceiling_margin: float = 1.0  # m kept below the ceiling
    obstacle_margin: float = 1.5  # m kept from obstacle surfaces grown by uav_radius
    top_margin: float = 2.0  # m kept above the top of an obstacle the UAV is over or near
    top_clearance: float = 2.0  # m: an obstacle whose top is within this below the UAV counts
    #   as a wall beside it, and one whose surface is within obstacle_margin + this as below it
    uav_margin: float = 2.0  # m kept beyond the env's collision_distance between UAVs
    escape: float = 1.0  # 1/s: speed away per metre inside a margin
    iterations: int = struct.field(pytree_node=False, default=3)

    def problems(self, env_params: EnvParams) -> list[str]:
        """Keys of the filter that disagree with the env (empty if none)."""
        p = []
        if not 0 < float(self.braking) <= 1:
            p.append(f"shield_braking: the filter would count on {float(self.braking):g} x "
                     f"env.max_accel ({float(env_params.max_accel):g} m/s^2) to brake; it "
                     f"must be in (0, 1] (more than the env allows is not there to use)")
        for name in ("ground_margin", "ceiling_margin", "obstacle_margin", "top_margin",
                     "top_clearance", "uav_margin", "escape"):
            if not float(getattr(self, name)) >= 0:
                p.append(f"shield_{name}: must be >= 0, got {float(getattr(self, name)):g}")
        if float(self.ground_margin) + float(self.ceiling_margin) >= float(env_params.ceiling):
            p.append(f"shield_ground_margin, shield_ceiling_margin: together "
                     f"{float(self.ground_margin) + float(self.ceiling_margin):g} m, no room "
                     f"below env.ceiling = {float(env_params.ceiling):g} m")
        return p


def shield_rates(stats: dict) -> dict[str, float]:
    """From per-episode statistics of a `Shielded` env (`rollout_stats`): the fraction of
    flying UAV-steps the filter changed, the mean action change where it did, and per cause
    the fraction of flying UAV-steps whose asked-for action violated it."""
    flying = max(float(stats["flying_steps"].sum()), 1.0)
    changed = float(stats["shield_steps"].sum())
    return {"intervention_rate": changed / flying,
            "mean_change": float(stats["shield_change"].sum()) / max(changed, 1.0),
            **{f"cause_{c}": float(stats[f"shield_{c}"].sum()) / flying for c in CAUSES}}


def safe_speed(d: jax.Array, margin, braking: jax.Array, dt, escape) -> jax.Array:
    """Largest speed toward a hazard d m away after which the UAV can still stop short of the
    margin (negative: it must move away)."""
    room = d - margin
    bdt = braking * dt
    return jnp.where(room >= 0, -bdt + jnp.sqrt(bdt * bdt + 2 * braking * jnp.maximum(room, 0)),
                     escape * room)


def _wall_distance(pos_h: jax.Array, rays: jax.Array, size) -> jax.Array:
    """(N, R) m from pos_h (N, 2) along each horizontal unit ray (R, 2) to the arena's side."""
    p, r = pos_h[:, None, :], rays[None]
    t = jnp.where(r > 1e-6, (size - p) / jnp.maximum(r, 1e-6),
                  jnp.where(r < -1e-6, p / jnp.maximum(-r, 1e-6), jnp.inf))
    return jnp.min(t, -1)


def _along_walls(o, axis_h, gap, to_axis, limit, params: EnvParams, shield: ShieldParams):
    """The moving obstacles' constraints of UAVs that cannot recede from them: where backing
    away along the line to an intruder's axis runs into a side wall closer behind the UAV
    than the intruder's grown radius plus margin (an intruder sweeps the ground up to the wall
    before it turns, and the geofence stops the UAV there), the constraint is taken along the
    wall instead: t · v' <= t · u - L / tau, with t the unit vector along the wall toward the
    intruder's axis, L the sideways distance the UAV still needs for the intruder to pass it
    and tau the time until the intruder closes the gap. Returns (normals (N, L, 3), limits
    (N, L)): the others unchanged."""
    rel, pos = o.ob_centre, o.pos[:, None, :2]  # (N, L, 2) to the axis; (N, 1, 2)
    reach = jnp.sqrt(jnp.sum(rel ** 2, -1)) - gap + shield.obstacle_margin  # grown radius
    behind = jnp.where(axis_h > 0, pos, params.arena_size - pos)  # to the wall at -n, per axis
    blocked = (behind < reach[..., None]) & (jnp.abs(axis_h) > 0.3)
    moving = jnp.sum(o.ob_vel ** 2, -1) > 0
    # Along x for a wall in y (checked first: the intruders cross the corridor in y), else y.
    along_x = blocked[..., 1]
    trapped = moving & (along_x | blocked[..., 0])
    side = jnp.where(along_x, rel[..., 0], rel[..., 1])
    sign = jnp.where(side >= 0, 1.0, -1.0)
    t = jnp.where(along_x[..., None], jnp.stack([sign, 0 * sign], -1),
                  jnp.stack([0 * sign, sign], -1))  # (N, L, 2), toward the axis' side
    approach = -jnp.sum(axis_h * (o.ob_vel - o.vel[:, None, :2]), -1)  # m/s, > 0: closing
    tau = jnp.maximum(gap - shield.obstacle_margin, 0.0) / jnp.maximum(approach, 0.1)
    needed = jnp.maximum(reach - jnp.abs(side), 0.0)
    wall_limit = jnp.sum(t * o.ob_vel, -1) - needed / jnp.maximum(tau, params.dt)
    use = trapped & (approach > 0)
    normal = jnp.concatenate([t, jnp.zeros_like(t[..., :1])], -1)
    return (jnp.where(use[..., None], normal, to_axis), jnp.where(use, wall_limit, limit))


def _constraints(obs: jax.Array, params: EnvParams, shield: ShieldParams, layout: ObsLayout):
    """(normals (N, C, 3), limits (N, C), active (N, C) bool, cause index (C,))."""
    o = decode_obs(obs, params, layout)
    n_uav = obs.shape[0]
    b = shield.braking * params.max_accel

    def speed(d, margin):
        return safe_speed(d, margin, b, params.dt, shield.escape)

    z = o.pos[:, 2]
    down, up = jnp.array([0.0, 0.0, -1.0]), jnp.array([0.0, 0.0, 1.0])
    normals, limits, active, causes = [], [], [], []

    def add(n, c, on, cause):
        normals.append(jnp.broadcast_to(n, c.shape + (3,)).reshape(n_uav, -1, 3))
        limits.append(c.reshape(n_uav, -1))
        active.append(jnp.broadcast_to(on, c.shape).reshape(n_uav, -1))
        causes.extend([CAUSES.index(cause)] * limits[-1].shape[1])

    add(down, speed(z, shield.ground_margin), jnp.ones_like(z, bool), "ground")
    add(up, speed(params.ceiling - z, shield.ceiling_margin), jnp.ones_like(z, bool), "ceiling")
    if layout.num_obstacles_observed:
        axis_h = o.ob_centre / jnp.sqrt(jnp.sum(o.ob_centre ** 2, -1, keepdims=True) + 1e-12)
        to_axis = jnp.concatenate([axis_h, jnp.zeros_like(axis_h[..., :1])], -1)
        gap = o.ob_surface - params.uav_radius
        beside = o.ob_visible & (o.ob_above > -shield.top_clearance) & (o.ob_surface > 0)
        # In the obstacle's frame (it moves at ob_vel, 0 for a building): n · (v' - u) <= s(d).
        closing = speed(gap, shield.obstacle_margin)
        if layout.obstacle_velocity:
            closing = closing + jnp.sum(axis_h * o.ob_vel, -1)
            to_axis, closing = _along_walls(o, axis_h, gap, to_axis, closing, params, shield)
        add(to_axis, closing, beside, "obstacle")
        below = o.ob_visible & (o.ob_above <= 0) & (
            gap < shield.obstacle_margin + shield.top_clearance)
        add(down, speed(-o.ob_above, shield.top_margin), below, "top")
    if layout.num_rays:
        angle = 2.0 * jnp.pi * jnp.arange(layout.num_rays) / layout.num_rays
        rays = jnp.stack([jnp.cos(angle), jnp.sin(angle), jnp.zeros_like(angle)], -1)
        # A ray that ends at a side wall sees the geofence, not a crash: left to the policy.
        wall = _wall_distance(o.pos[:, :2], rays[:, :2], params.arena_size)
        seen = o.rays < jnp.minimum(params.sensing_radius - 1e-3, wall - 0.5)
        seen = seen & ~o.ray_missing  # a dropped ray reads 0 but saw nothing
        add(rays, speed(o.rays, shield.obstacle_margin), seen, "ray")
    if layout.num_neighbours:
        dist = jnp.sqrt(jnp.sum(o.nb_rel_pos ** 2, -1) + 1e-12)
        toward = o.nb_rel_pos / dist[..., None]
        their_vel = o.vel[:, None, :] + o.nb_rel_vel
        # A neighbour flying away is not counted on to keep doing so (min(., 0)): the geofence
        # stops one dead at a side wall, and one boxed in by others cannot go on; counting on
        # it let a follower run into a leader stopped in an arena corner.
        closing_ok = jnp.minimum(jnp.sum(toward * their_vel, -1), 0.0) + speed(
            dist, params.collision_distance + shield.uav_margin)
        add(toward, closing_ok, o.nb_visible, "uav")
    return (jnp.concatenate(normals, 1), jnp.concatenate(limits, 1),
            jnp.concatenate(active, 1), jnp.array(causes))


ESCAPE_HORIZON = 8  # steps (4 s at dt = 0.5) the escape search looks ahead
ESCAPE_DIRECTIONS = 16  # horizontal directions it tries at full speed


def _escape(o, v_safe, params: EnvParams, shield: ShieldParams) -> jax.Array:
    """The projected velocity v_safe (N, 3), or, where it leads into an obstacle's margin
    within ESCAPE_HORIZON steps while the intruders and buildings in view keep their
    velocities, one step toward the horizontal velocity (full speed in one of
    ESCAPE_DIRECTIONS, or v_safe itself) that keeps the largest clearance over the horizon.
    One half-space per hazard cannot escape two hazards closing from opposite sides (two
    intruders, or an intruder and a building): the search can. The UAV is assumed to change
    its horizontal velocity by at most max_accel dt per step and axis (the action's box)."""
    accel_dt = params.max_accel * params.dt
    beside = o.ob_visible & (o.ob_above > -shield.top_clearance)  # (N, L), as the constraints
    reach = jnp.sqrt(jnp.sum(o.ob_centre ** 2, -1)) - o.ob_surface + params.uav_radius \
        + shield.obstacle_margin  # grown radius plus margin (m)
    angle = 2.0 * jnp.pi * jnp.arange(ESCAPE_DIRECTIONS) / ESCAPE_DIRECTIONS
    ring = params.max_speed_h * jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)
    v_h = o.vel[:, :2]
    targets = jnp.concatenate([v_safe[:, None, :2], jnp.broadcast_to(
        ring, (v_h.shape[0],) + ring.shape)], 1)  # (N, C, 2), candidate 0 = v_safe
    k = jnp.arange(1, ESCAPE_HORIZON + 1, dtype=v_h.dtype)[:, None, None, None]  # (H,1,1,1)
    vel_k = v_h[None, :, None] + jnp.clip(targets[None] - v_h[None, :, None],
                                          -k * accel_dt, k * accel_dt)  # (H, N, C, 2)
    moved = jnp.cumsum(vel_k, axis=0) * params.dt  # (H, N, C, 2) UAV displacement after k steps
    drift = k[..., None] * params.dt * o.ob_vel[None, :, None]  # (H, N, 1, L, 2) obstacles
    rel = o.ob_centre[None, :, None] + drift - moved[:, :, :, None]  # (H, N, C, L, 2)
    clearance = jnp.sqrt(jnp.sum(rel ** 2, -1)) - reach[None, :, None]
    clearance = jnp.where(beside[None, :, None], clearance, jnp.inf)
    worst = jnp.min(clearance, axis=(0, 3))  # (N, C)
    best = jnp.argmax(worst, -1)
    trapped = worst[:, 0] < 0.0  # v_safe itself runs into a margin within the horizon
    chosen = jnp.take_along_axis(targets, best[:, None, None], 1)[:, 0]
    step = v_h + jnp.clip(chosen - v_h, -accel_dt, accel_dt)
    return jnp.where(trapped[:, None], jnp.concatenate([step, v_safe[:, 2:]], -1), v_safe)


def safety_filter(obs: jax.Array, action: jax.Array, params: EnvParams, shield: ShieldParams,
                  layout: ObsLayout) -> tuple[jax.Array, dict]:
    """obs (N, O) of UAVEnv with this layout, action (N, 3) -> (safe action (N, 3) in [-1, 1],
    info): info["intervened"] (N,) bool, info["change"] (N,) norm of the action change,
    info["cause"] (N, len(CAUSES)) bool: which kinds of hazard the asked-for action violated."""
    clean = sanitise_action(action).action
    o = decode_obs(obs, params, layout)
    accel_dt = params.max_accel * params.dt
    v_nominal = o.vel + clean * accel_dt
    normals, limits, active, causes = _constraints(obs, params, shield, layout)
    limits = jnp.where(jnp.isfinite(limits), limits, 0.0)

    def sweep(_, v):
        def project(v, k):
            n, c, on = normals[:, k], limits[:, k], active[:, k]
            excess = jnp.where(on, jnp.maximum(jnp.sum(n * v, -1) - c, 0.0), 0.0)
            return v - excess[:, None] * n, None

        return jax.lax.scan(project, v, jnp.arange(limits.shape[1]))[0]

    v_safe = jax.lax.fori_loop(0, shield.iterations, sweep, v_nominal)
    if layout.obstacle_velocity:  # a world with intruders: look ahead where they close in
        v_safe = _escape(o, v_safe, params, shield)
    safe = jnp.clip((v_safe - o.vel) / accel_dt, -1.0, 1.0)
    violated = active & (jnp.einsum("nck,nk->nc", normals, v_nominal) > limits + 1e-6)
    change = jnp.sqrt(jnp.sum((safe - clean) ** 2, -1))
    intervened = change > 1e-6
    # Untouched means bit for bit: the round trip through the velocity above is exact in
    # eager arithmetic but, compiled, may come back an ulp off.
    safe = jnp.where(intervened[:, None], safe, clean)
    cause = jnp.stack([jnp.any(violated & (causes == i), -1) for i in range(len(CAUSES))], -1)
    return safe, {"intervened": intervened, "change": change, "cause": cause}


@struct.dataclass
class ShieldedState:
    env_state: Any
    obs: jax.Array  # (N, O) the observation the next action is chosen on

    def __getattr__(self, name):  # pos, arrived, ... of the UAVEnv state (for pictures)
        if name == "env_state":
            raise AttributeError(name)
        return getattr(self.env_state, name)


class Shielded(Wrapper):
    """`UAVEnv` whose actions pass through
    `safety_filter` first. The observation is kept in the state, so filtering costs no second
    observation. Adds episode metrics: shield_steps (UAV-steps the filter changed),
    shield_change (sum of the action changes), shield_<cause> (UAV-steps whose asked-for
    action violated that kind of constraint), and flying_steps (UAV-steps flown)."""

    def __init__(self, env, shield: ShieldParams = ShieldParams()):
        self.env, self.shield = env, shield
        self.layout = getattr(env, "unwrapped", env).obs_layout

    def __eq__(self, other):
        return type(other) is type(self) and (other.env, other.shield) == (self.env, self.shield)

    def __hash__(self):
        return hash((type(self), self.env, self.shield))

    @property
    def episode_metrics(self) -> dict[str, EpisodeMetric]:
        extra = {"shield_steps": EpisodeMetric("sum", dtype="int32", logged=True),
                 "shield_change": EpisodeMetric("sum"),
                 "flying_steps": EpisodeMetric("sum", dtype="int32", logged=True),
                 **{f"shield_{c}": EpisodeMetric("sum", dtype="int32") for c in CAUSES}}
        return {**self.env.episode_metrics, **extra}

    def reset(self, key, params):
        obs, state = self.env.reset(key, params)
        return obs, ShieldedState(state, obs)

    def step(self, key, state: ShieldedState, action, params):
        safe, f = safety_filter(state.obs, action, params, self.shield, self.layout)
        flying = self.env.active(state.env_state)
        obs, env_state, reward, done, info = self.env.step(key, state.env_state, safe, params)
        on = flying & f["intervened"]
        info["shield"] = {"intervened": on, "change": jnp.where(flying, f["change"], 0.0)}
        info["metrics"] = {**info["metrics"],
                           "shield_steps": jnp.sum(on),
                           "shield_change": jnp.sum(info["shield"]["change"]),
                           "flying_steps": jnp.sum(flying),
                           **{f"shield_{c}": jnp.sum(flying & f["cause"][:, i])
                              for i, c in enumerate(CAUSES)}}
        return obs, ShieldedState(env_state, obs), reward, done, info

    def observe(self, state: ShieldedState, params):
        return state.obs

    def global_state(self, state: ShieldedState, params):
        # From the kept observation: recomputing it (as UAVEnv.global_state does) would cost
        # a second observation per step.
        return sensing.global_state_from_obs(state.obs, state.env_state)

    def active(self, state: ShieldedState):
        return self.env.active(state.env_state)


class UAVShield:
    """This filter as the registry names it for the UAV world (`EnvSpec.shield`)."""

    @staticmethod
    def settings(values: dict) -> ShieldParams:
        """ShieldParams of a config's shield settings ({"braking": ..., ...})."""
        return ShieldParams(**values)

    @staticmethod
    def problems(settings: ShieldParams, params: EnvParams) -> list[str]:
        return settings.problems(params)

    @staticmethod
    def wrap(env, settings: ShieldParams) -> "Shielded":
        return Shielded(env, settings)

    @staticmethod
    def apply(env, params: EnvParams, settings: ShieldParams, obs: jax.Array,
              action: jax.Array) -> jax.Array:
        """One step's actions (N, 3) through the filter, from the observations (N, O)."""
        layout = getattr(env, "unwrapped", env).obs_layout
        return safety_filter(obs, action, params, settings, layout)[0]

    rates = staticmethod(shield_rates)


UAV_SHIELD = UAVShield()
