"""The UAV world flown on a real quadrotor model: crazyflow's (optional extra `jaxuav[crazyflow]`).

Everything but the motion is `UAVEnv`'s: scenarios, obstacles, sensing, collisions, arrival,
coverage, reward, and so the safety filter and the planners. The motion is crazyflow's: each
UAV is a Holybro X500 (crazyflow's identified model: 2.28 kg, 4 x 12.13 N of thrust, its fitted
`so_rpy` attitude response or a variant, a Mellinger controller), simulated at 500 Hz.

Why the X500 at full scale: the arena is 200 m with speed limits of 12 m/s across and 4 m/s up,
and the default envelope's corner command (4, 4, 4) m/s^2 needs |a - g| = 15.2 m/s^2 of specific
thrust, well inside the X500's 21.3 (a tilt of 32 deg). crazyflow's Crazyflies (30 g, 2.4 to
3.7 m/s^2 of thrust margin over hover) could fly the same plans only in an arena scaled down
about 50 times, and a plan's numbers (obstacle gaps, the safety filter's braking envelope, the
sensing radius) would not carry over; so the Crazyflie models are not offered.

One policy step (params.dt, 0.5 s by default) of a flying UAV:
  1. the commanded acceleration a = max_accel * action (m/s^2; its norm limited to
     accel_norm_limit, as the envelope world does, inf by default) drives a reference: a double
     integrator with the point mass's speed limits, v1 = limit(v0 + a dt), and a geofence
     that brakes (`reference_step`), p1 = clip(p0 + (v0 + v1) dt / 2). The reference is
     carried from step to step and re-anchored to the vehicle's measured state where the two
     are more than REANCHOR_M apart (a vehicle that fell behind is not made to chase a point it
     cannot reach);
  2. crazyflow's Mellinger state controller tracks that segment at CONTROL_HZ (position,
     velocity and feed-forward acceleration set-points, yaw 0) and its dynamics run at
     PHYSICS_HZ; wind (wind_mean + gust, m/s^2) is a disturbance force of mass * wind on the
     vehicle, not part of the reference;
  3. the vehicle's true position and velocity are the UAV's, and feed the next observation.
A UAV no longer flying (arrived or crashed) holds its place (its reference stops).

Crash causes beyond the point mass's (ground, obstacle, UAV), in this order of precedence
after those: "flip", the body's z axis more than FLIP_TILT_DEG from vertical at any physics
step; "envelope", the vehicle more than ENVELOPE_MARGIN_M outside the arena box (the reference
stays inside it: the geofence is the reference's); "nonfinite", a non-finite vehicle state (a
numerical blow-up), after which that vehicle is reset at rest at its reference so it never
poisons the batch. info adds "crash_flip", "crash_envelope", "crash_nonfinite" (N,) bool,
"tracking_error" (N,) m (vehicle to reference at the step's end), "saturated" (N,) bool (the
reference asked for more specific thrust, |a - g|, than the vehicle's thrust allows).
"""

from __future__ import annotations

import importlib.util
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxuav.env.protocol import EpisodeMetric
from jaxuav.envs.uav import dynamics
from jaxuav.envs.uav.env import SHAPES, UAVEnv
from jaxuav.envs.uav.types import EnvParams, EnvState

# jaxuav's vehicle names and crazyflow's; the dynamics models crazyflow identified for each.
VEHICLES = {"x500": "hb_x500"}
DYNAMICS = {"x500": ("so_rpy", "so_rpy_rotor", "so_rpy_rotor_drag")}
INSTALL = 'pip install "jaxuav[crazyflow]"'
PHYSICS_HZ = 500  # crazyflow's default physics rate
CONTROL_HZ = 100  # its Mellinger state controller's rate
FLIP_TILT_DEG = 90.0
ENVELOPE_MARGIN_M = 2.0
REANCHOR_M = 5.0
GRAVITY = 9.81  # m/s^2, crazyflow's


def available() -> bool:
    """Whether the extra is installed (without importing it: its imports are heavy)."""
    return importlib.util.find_spec("crazyflow") is not None


def problems(vehicle: str, dynamics_model: str) -> list[str]:
    """What is wrong with a vehicle and dynamics choice, each line naming its option; the
    missing extra included."""
    out = []
    if vehicle not in VEHICLES:
        out.append(f"vehicle: unknown vehicle {vehicle!r}; allowed: {', '.join(VEHICLES)}")
    elif dynamics_model not in DYNAMICS[vehicle]:
        out.append(f"dynamics: crazyflow has no {dynamics_model!r} model of the {vehicle}; "
                   f"allowed: {', '.join(DYNAMICS[vehicle])}")
    if not available():
        out.append(f"sim: crazyflow is not installed; install the extra: {INSTALL}")
    return out


def _crazyflow():
    """crazyflow, imported on first use. It needs SCIPY_ARRAY_API=1 set before scipy is first
    imported, which `import jaxuav` does when the extra is installed."""
    try:
        import crazyflow
    except RuntimeError as err:  # scipy was imported first, without the flag
        raise RuntimeError(f"crazyflow cannot be imported in this process: {err} Set "
                           "SCIPY_ARRAY_API=1 before starting Python, or import jaxuav "
                           "before scipy.") from err
    return crazyflow


@struct.dataclass
class Vehicle:
    """What `EnvState.vehicle` holds for N UAVs: crazyflow's state of one world of N drones,
    the reference (ref_pos, ref_vel (N, 3) m, m/s) and the last step's flags (N,)."""

    sim: Any
    ref_pos: jax.Array
    ref_vel: jax.Array
    flip: jax.Array
    envelope: jax.Array
    nonfinite: jax.Array
    tracking_error: jax.Array
    saturated: jax.Array


def reference_step(pos: jax.Array, vel: jax.Array, accel: jax.Array, params: EnvParams
                   ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One dt of the reference for the commanded accel (N, 3): (pos, vel at its end, fence
    (N,) bool: clamped at a side wall or the ceiling). A continuous double integrator, so the
    set-points within the step are p0 + v0 t + (v1 - v0) t^2 / (2 dt).

    The geofence brakes: the speed toward a side wall or the ceiling at the step's end is at
    most sqrt(2 b gap), b = max_accel (m/s^2) and gap the distance left to the wall then, so
    the reference stops at a wall with at most b of braking instead of at once (which no
    vehicle can follow: the point mass's instant stop put the X500 metres past the wall).
    """
    vel1 = dynamics.limit_speed(vel + accel * params.dt, params)
    upper = jnp.stack([params.arena_size, params.arena_size, params.ceiling])
    brake_dt = params.max_accel * params.dt
    # v1 on the braking curve: v1^2 = 2 b (g0 - (v0 + v1) dt / 2), g0 the gap at the start.
    def stopping_speed(gap, v_toward):
        disc = brake_dt ** 2 - 4.0 * (brake_dt * v_toward - 2.0 * params.max_accel * gap)
        return jnp.maximum(0.5 * (jnp.sqrt(jnp.maximum(disc, 0.0)) - brake_dt), 0.0)
    v_up = stopping_speed(jnp.maximum(upper - pos, 0.0), vel)
    v_down = stopping_speed(jnp.maximum(pos, 0.0), -vel)
    braked = jnp.clip(vel1, -v_down, v_up)
    vel1 = braked.at[:, 2].set(jnp.minimum(vel1[:, 2], v_up[:, 2]))  # the ground: no fence
    raw = pos + 0.5 * (vel + vel1) * params.dt
    pos1 = jnp.clip(raw, 0.0, upper)
    clamped = pos1 != raw
    fence = jnp.any(clamped.at[:, 2].set(raw[:, 2] > params.ceiling), axis=-1)
    return pos1, jnp.where(clamped, 0.0, vel1), fence


def tilt_cos(quat: jax.Array) -> jax.Array:
    """(...) cosine of the angle between the body z axis and the vertical; quat (..., 4) xyzw."""
    return 1.0 - 2.0 * (quat[..., 0] ** 2 + quat[..., 1] ** 2)


class CrazyflowUAVEnv(UAVEnv):
    """`UAVEnv` whose UAVs are crazyflow quadrotors (see the module docstring).

    vehicle: "x500"; dynamics: one of DYNAMICS[vehicle]; dt: the policy step in s, which fixes
    how many control ticks a step holds (params.dt must equal it); the shape arguments are
    UAVEnv's. Building one builds crazyflow's simulation of N drones (a second or two)."""

    def __init__(self, vehicle: str = "x500", dynamics: str = "so_rpy", dt: float = 0.5,
                 **shapes: int):
        super().__init__(**shapes)
        wrong = problems(vehicle, dynamics)
        ticks = dt * CONTROL_HZ
        if not ticks >= 1 or abs(ticks - round(ticks)) > 1e-9:
            wrong.append(f"dt: must be a whole number of {CONTROL_HZ} Hz control ticks, "
                         f"got {dt}")
        if wrong:
            raise ValueError("\n".join(wrong))
        self.vehicle, self.dynamics, self.dt = vehicle, dynamics, float(dt)
        self.ticks = int(round(ticks))
        cf = _crazyflow()
        from crazyflow.dynamics import load_params

        sim = _quietly(lambda: cf.Sim(
            n_worlds=1, n_drones=self.num_uavs, drone=cf.Drone(VEHICLES[vehicle]),
            dynamics=cf.Dynamics(dynamics), control=cf.Control.state, freq=PHYSICS_HZ,
            state_freq=CONTROL_HZ, attitude_freq=PHYSICS_HZ))
        self._sim_step = sim._step  # pure: (SimData, n_steps) -> SimData
        self._template = sim.data  # one world at rest, quaternion identity
        model = load_params(cf.Dynamics(dynamics), cf.Drone(VEHICLES[vehicle]))
        self.mass = float(model["mass"])
        self.max_specific_thrust = 4.0 * float(model["thrust_max"]) / self.mass  # m/s^2
        self.episode_metrics = {
            **self.episode_metrics,
            "crash_flip": EpisodeMetric("sum", dtype="int32", logged=True),
            "crash_envelope": EpisodeMetric("sum", dtype="int32", logged=True),
            "crash_nonfinite": EpisodeMetric("sum", dtype="int32", logged=True),
            "tracking_error": EpisodeMetric("max"),  # m, the episode's worst, over its UAVs
            "saturated_steps": EpisodeMetric("sum", dtype="int32"),  # UAV-steps
        }

    def _shapes(self) -> tuple:
        return (*super()._shapes(), self.vehicle, self.dynamics, self.dt)

    def __repr__(self) -> str:
        return (f"{super().__repr__()[:-1]}, vehicle={self.vehicle!r}, "
                f"dynamics={self.dynamics!r}, dt={self.dt})")

    @classmethod
    def like(cls, env: UAVEnv, vehicle: str = "x500", dynamics: str = "so_rpy",
             dt: float = 0.5) -> "CrazyflowUAVEnv":
        """The crazyflow world of the same shapes as a point-mass UAVEnv."""
        return cls(vehicle, dynamics, dt, **{k: getattr(env, k) for k in SHAPES})

    def check_params(self, params: EnvParams) -> list[str]:
        out = super().check_params(params)
        if abs(float(params.dt) - self.dt) > 1e-9:
            out.append(f"dt: this crazyflow world steps {self.dt} s per decision, got "
                       f"{float(params.dt)}")
        return out

    # ---------------------------------------------------------------------------- vehicles
    def _at_rest(self, pos: jax.Array) -> Any:
        """crazyflow's state of N drones at rest at pos (N, 3), level, controller reset."""
        states = self._template.states.replace(pos=pos[None], vel=jnp.zeros_like(pos)[None])
        return self._template.replace(states=states)

    def reset(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        obs, state = super().reset(key, params)
        n = self.num_uavs
        no = jnp.zeros(n, bool)
        vehicle = Vehicle(sim=self._at_rest(state.pos), ref_pos=state.pos, ref_vel=state.vel,
                          flip=no, envelope=no, nonfinite=no, tracking_error=jnp.zeros(n),
                          saturated=no)
        return obs, state.replace(vehicle=vehicle)

    def fly(self, key: jax.Array, state: EnvState, accel: jax.Array, params: EnvParams
            ) -> tuple[dynamics.Motion, Vehicle]:
        from crazyflow.sim.functional import state_control

        v: Vehicle = state.vehicle
        flying = state.flying[:, None]
        size = dynamics.norm(accel, 1e-12)[:, None]  # as the envelope world limits it
        accel = jnp.where(size > params.accel_norm_limit,
                          accel * params.accel_norm_limit / size, accel)
        # Re-anchor a reference the vehicle fell too far behind; hold those no longer flying.
        far = dynamics.norm(v.ref_pos - state.pos)[:, None] > REANCHOR_M
        p0 = jnp.where(far, state.pos, v.ref_pos)
        v0 = jnp.where(far, state.vel, v.ref_vel)
        p1, v1, fence = reference_step(p0, v0, jnp.where(flying, accel, 0.0), params)
        p1, v1 = jnp.where(flying, p1, state.pos), jnp.where(flying, v1, 0.0)
        p0, v0 = jnp.where(flying, p0, state.pos), jnp.where(flying, v0, 0.0)
        a = (v1 - v0) / params.dt
        saturated = dynamics.norm(a + jnp.array([0.0, 0.0, GRAVITY])) > self.max_specific_thrust

        wind = params.wind_mean + self.gust(key, params)
        sim = v.sim.replace(states=v.sim.states.replace(force=(self.mass * wind)[None]))
        steps_per_tick = PHYSICS_HZ // CONTROL_HZ
        yaw0 = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]), (*p0.shape[:-1], 7))

        def tick(carry, k):
            sim, cos_min = carry
            t = (k + 1) / CONTROL_HZ
            cmd = jnp.concatenate([p0 + v0 * t + 0.5 * a * t * t, v0 + a * t, a, yaw0], -1)
            sim = self._sim_step(state_control(sim, cmd[None]), steps_per_tick)
            cos = jnp.where(jnp.isfinite(sim.states.quat[0]).all(-1),
                            tilt_cos(sim.states.quat[0]), -1.0)
            return (sim, jnp.minimum(cos_min, cos)), None

        (sim, cos_min), _ = jax.lax.scan(tick, (sim, jnp.ones(self.num_uavs)),
                                         jnp.arange(self.ticks))
        s = sim.states
        nonfinite = ~(jnp.isfinite(s.pos[0]).all(-1) & jnp.isfinite(s.vel[0]).all(-1)
                      & jnp.isfinite(s.quat[0]).all(-1) & jnp.isfinite(s.ang_vel[0]).all(-1))
        # A blown-up vehicle restarts at rest at its reference; the UAV itself is lost.
        fresh = self._at_rest(p1)
        sim = jax.tree.map(lambda x, y: _where_drone(nonfinite, y, x, self.num_uavs), sim, fresh)
        pos = jnp.where(nonfinite[:, None], p1, sim.states.pos[0])
        vel = jnp.where(nonfinite[:, None], 0.0, sim.states.vel[0])
        upper = jnp.stack([params.arena_size, params.arena_size, params.ceiling])
        outside = jnp.maximum(-pos, pos - upper).max(-1)
        envelope = outside > ENVELOPE_MARGIN_M
        flip = cos_min < jnp.cos(jnp.deg2rad(FLIP_TILT_DEG))
        inside = jnp.clip(pos, 0.0, upper)
        motion = dynamics.Motion(pos=inside, vel=jnp.where(inside != pos, 0.0, vel),
                                 below_ground=pos[:, 2] <= 0.0, fence=fence,
                                 lost=flip | envelope | nonfinite)
        on = state.flying
        vehicle = Vehicle(sim=sim, ref_pos=p1, ref_vel=v1, flip=on & flip,
                          envelope=on & envelope, nonfinite=on & nonfinite,
                          tracking_error=jnp.where(on, dynamics.norm(pos - p1), 0.0),
                          saturated=on & saturated)
        return motion, vehicle

    def step(self, key, state, action, params):
        obs, new_state, reward, done, info = super().step(key, state, action, params)
        v: Vehicle = new_state.vehicle
        point_mass = info["crash_ground"] | info["crash_obstacle"] | info["crash_uav"]
        crashed_now = new_state.crashed & ~state.crashed
        causes = {}
        for name in ("nonfinite", "flip", "envelope"):  # the first cause that applies
            causes[name] = crashed_now & getattr(v, name) & ~point_mass
            point_mass = point_mass | causes[name]
        for name, hit in causes.items():
            info[f"crash_{name}"] = hit
            info["metrics"][f"crash_{name}"] = jnp.sum(hit)
        info["tracking_error"] = v.tracking_error
        info["saturated"] = v.saturated
        info["metrics"]["tracking_error"] = jnp.max(v.tracking_error)
        info["metrics"]["saturated_steps"] = jnp.sum(v.saturated)
        return obs, new_state, reward, done, info


def _quietly(build):
    """build() without MuJoCo's warnings: building crazyflow's scene warns that a spec has an
    empty prefix (harmless: the scene is never saved), and MuJoCo's default handler would print
    it and write MUJOCO_LOG.TXT into the working directory."""
    import warnings

    import mujoco

    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda message: None)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Attaching a spec with an empty prefix")
            return build()
    finally:
        mujoco.set_mju_user_warning(previous)


def _where_drone(bad: jax.Array, replacement: jax.Array, x: jax.Array, n: int) -> jax.Array:
    """x with drone i's entries replaced where bad[i], for leaves laid out (1, N, ...)."""
    if not hasattr(x, "shape") or x.ndim < 2 or x.shape[:2] != (1, n) or \
            not jnp.issubdtype(x.dtype, jnp.floating):
        return x
    return jnp.where(bad.reshape(1, n, *[1] * (x.ndim - 2)), replacement, x)
