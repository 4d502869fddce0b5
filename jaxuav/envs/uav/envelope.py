"""The UAV world with a flight envelope a real multirotor has (e.g. `UAV-x500-v0`), in jaxuav's
own fast dynamics, so that policies are trained for the vehicle they will fly.

The point mass (`dynamics.integrate`) takes any acceleration in the box [-max_accel, max_accel]^3
at once. Here, per step of dt s, for each flying UAV:
  1. the command a_c = max_accel * action is limited by its norm, |a_c| <= accel_norm_limit,
     and scaled by the episode's thrust_gain g (achieved over commanded: a mass or battery the
     controller does not know);
  2. it is made flyable: the specific thrust f = g a_c + (0, 0, 9.81) must lie within
     max_tilt_deg of vertical, have a vertical part >= min_thrust_accel and a norm <=
     the episode's thrust_accel (m/s^2, the vehicle's maximum thrust over its mass). The tilt is
     limited first (horizontal part scaled down), then the norm (f scaled down), then the
     vertical floor; all three sets are convex, so a lagged mix of flyable accelerations stays
     flyable;
  3. the achieved acceleration follows it with a first-order lag of the episode's response
     time tau: a' = a_f + (a - a_f) exp(-dt / tau) (tau = 0: at once);
  4. linear drag -drag v and the wind (wind_mean plus the episode's steady wind of
     wind_speed m/s^2 in a uniformly drawn horizontal direction, plus gusts) are added, and
     the point mass's integration follows (speed limits, geofence).
The episode's draws (uniform over EnvParams' ranges: thrust_accel, response_time, drag,
thrust_gain, wind_speed) are made at reset from a key of their own, so the scenario itself is
the point mass's for the same key. With every limit off (accel_norm_limit and thrust_accel
inf, max_tilt_deg 180, min_thrust_accel -inf, response_time, drag and wind_speed 0,
thrust_gain 1) the world is the point mass, bit for bit.

`state.vehicle` holds `Envelope`: the achieved acceleration (N, 3) and the episode's draws.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxuav.envs.uav import dynamics
from jaxuav.envs.uav.env import UAVEnv
from jaxuav.envs.uav.types import EnvParams, EnvState

GRAVITY = 9.81  # m/s^2


@struct.dataclass
class Envelope:
    """One episode's vehicle: accel (N, 3) m/s^2 achieved last step; per-episode draws (N,):
    thrust_accel m/s^2, response_time s, drag 1/s, thrust_gain; wind (3,) m/s^2 steady."""

    accel: jax.Array
    thrust_accel: jax.Array
    response_time: jax.Array
    drag: jax.Array
    thrust_gain: jax.Array
    wind: jax.Array


def draw(key: jax.Array, params: EnvParams, num_uavs: int) -> Envelope:
    """The episode's vehicle: each range of params drawn uniformly, one value per UAV (the
    steady wind: one for the team)."""
    # One PRNG call for all of them: under auto-reset a reset runs on every step, and on CPU
    # each separate call costs a small loop of its own.
    u = jax.random.uniform(key, (4 * num_uavs + 2,))

    def uniform(i, bounds):
        return bounds[0] + u[i * num_uavs:(i + 1) * num_uavs] * (bounds[1] - bounds[0])

    heading = 2 * jnp.pi * u[-2]
    speed = params.wind_speed[0] + u[-1] * (params.wind_speed[1] - params.wind_speed[0])
    return Envelope(
        accel=jnp.zeros((num_uavs, 3)),
        thrust_accel=uniform(0, params.thrust_accel),
        response_time=uniform(1, params.response_time),
        drag=uniform(2, params.drag),
        thrust_gain=uniform(3, params.thrust_gain),
        wind=speed * jnp.stack([jnp.cos(heading), jnp.sin(heading), 0.0]))


def flyable(accel: jax.Array, thrust_accel: jax.Array, params: EnvParams) -> jax.Array:
    """(N, 3) the commanded accelerations made flyable (step 2 of the module docstring);
    exactly `accel` where no limit binds. Written per component, without slices or
    concatenations, so XLA fuses it into one loop (it is on every step's path)."""
    fx, fy, fz = accel[:, 0], accel[:, 1], accel[:, 2] + GRAVITY
    horizontal = jnp.sqrt(fx * fx + fy * fy + 1e-12)
    tan_tilt = jnp.tan(jnp.deg2rad(jnp.minimum(params.max_tilt_deg, 89.99)))
    allowed_h = jnp.where(params.max_tilt_deg >= 180.0, jnp.inf,
                          jnp.maximum(fz, 0.0) * tan_tilt)
    tilt = jnp.minimum(1.0, allowed_h / horizontal)  # the horizontal part's scale
    gx, gy = fx * tilt, fy * tilt
    size = jnp.sqrt(gx * gx + gy * gy + fz * fz + 1e-12)
    thrust = jnp.minimum(1.0, thrust_accel / size)  # the whole thrust's scale
    gz = fz * thrust
    binds = (horizontal > allowed_h) | (size > thrust_accel) | (gz < params.min_thrust_accel)
    limited = jnp.stack([gx * thrust, gy * thrust,
                         jnp.maximum(gz, params.min_thrust_accel) - GRAVITY], -1)
    return jnp.where(binds[:, None], limited, accel)


class EnvelopeUAVEnv(UAVEnv):
    """`UAVEnv` whose UAVs fly a real vehicle's envelope (see the module docstring); the
    constructor's arguments are UAVEnv's."""

    def reset(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        obs, state = super().reset(key, params)
        return obs, state.replace(vehicle=draw(jax.random.fold_in(key, 1), params,
                                               self.num_uavs))

    def fly(self, key: jax.Array, state: EnvState, accel: jax.Array, params: EnvParams
            ) -> tuple[dynamics.Motion, Envelope]:
        v: Envelope = state.vehicle
        size = dynamics.norm(accel, 1e-12)
        accel = jnp.where((size > params.accel_norm_limit)[:, None],
                          accel * (params.accel_norm_limit / size)[:, None], accel)
        target = flyable(accel * v.thrust_gain[:, None], v.thrust_accel, params)
        decay = jnp.exp(-params.dt / jnp.maximum(v.response_time, 1e-9))
        decay = jnp.where(v.response_time > 0, decay, 0.0)[:, None]
        achieved = target + (v.accel - target) * decay
        # A UAV no longer flying keeps no momentum into its next command.
        achieved = jnp.where(state.flying[:, None], achieved, 0.0)
        total = achieved - v.drag[:, None] * state.vel + params.wind_mean + v.wind
        motion = dynamics.integrate(state.pos, state.vel, total + self.gust(key, params),
                                    params)
        return motion, v.replace(accel=achieved)

    def check_params(self, params: EnvParams) -> list[str]:
        out = super().check_params(params)
        for name in ("thrust_accel", "response_time", "drag", "thrust_gain", "wind_speed"):
            lo, hi = (float(x) for x in getattr(params, name))
            if not lo <= hi:
                out.append(f"{name}: a range (low, high) with low <= high, got ({lo}, {hi})")
            elif lo < 0 or (name == "thrust_gain" and lo <= 0):
                out.append(f"{name}: must be {'> 0' if name == 'thrust_gain' else '>= 0'}, "
                           f"got ({lo}, {hi})")
        if not 0.0 < float(params.max_tilt_deg) <= 180.0:
            out.append(f"max_tilt_deg: must be in (0, 180], got {float(params.max_tilt_deg)}")
        if float(params.accel_norm_limit) <= 0:
            out.append(f"accel_norm_limit: must be > 0, got {float(params.accel_norm_limit)}")
        # The envelope must fit the weakest vehicle the ranges can draw: a command of the
        # full norm limit straight up needs thrust_accel >= limit + g.
        weakest, limit = float(params.thrust_accel[0]), float(params.accel_norm_limit)
        if weakest <= GRAVITY:
            out.append(f"thrust_accel: the weakest vehicle drawn ({weakest:g} m/s^2) cannot "
                       f"hover against {GRAVITY} m/s^2 of gravity")
        elif limit != float("inf") and limit > weakest - GRAVITY:
            out.append(f"accel_norm_limit: {limit:g} m/s^2 is more than the weakest vehicle's "
                       f"thrust allows upward ({weakest:g} - {GRAVITY} = "
                       f"{weakest - GRAVITY:.2f} m/s^2): lower it or raise thrust_accel")
        return out
