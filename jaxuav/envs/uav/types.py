"""Environment data types: the physical parameters (a pytree) and the state."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class EnvParams:
    """Physical numbers of the scenario (SI units). A pytree: vmap it for sweeps.

    Changing any of these never recompiles a jitted step that takes params as an argument.
    """

    # Arena: x, y in [0, arena_size] m, z in [0, ceiling] m; ground at z = 0.
    arena_size: float = 200.0
    ceiling: float = 60.0
    dt: float = 0.5  # s per step
    max_steps: int = 200  # episode limit (steps); 100 s at dt = 0.5

    # Point-mass dynamics.
    max_accel: float = 4.0  # m/s^2 for an action of norm 1 per axis
    max_speed_h: float = 12.0  # m/s, horizontal speed limit
    max_speed_v: float = 4.0  # m/s, vertical speed limit
    wind_mean: jax.Array = struct.field(default_factory=lambda: jnp.zeros(3))  # m/s^2
    wind_std: float = 0.0  # m/s^2, per-step Gaussian gust (0 = no wind)

    # A real vehicle's flight envelope, read by the envelope world only (jaxuav.envs.uav.envelope,
    # e.g. UAV-x500-v0; the point mass ignores these). Ranges (low, high) are drawn per episode
    # and UAV (domain randomisation); (x, x) fixes a value. These defaults are "off".
    accel_norm_limit: float = float("inf")  # m/s^2, on the norm of the commanded acceleration
    thrust_accel: tuple = (float("inf"), float("inf"))  # m/s^2, max thrust / mass
    min_thrust_accel: float = float("-inf")  # m/s^2, min thrust / mass (vertical part)
    max_tilt_deg: float = 180.0  # of the thrust from vertical
    response_time: tuple = (0.0, 0.0)  # s, first-order lag of the achieved acceleration
    drag: tuple = (0.0, 0.0)  # 1/s, linear drag per unit mass
    thrust_gain: tuple = (1.0, 1.0)  # achieved over commanded acceleration
    wind_speed: tuple = (0.0, 0.0)  # m/s^2, a steady wind per episode, random heading

    # Geometry of events.
    collision_distance: float = 2.0  # m, UAV-UAV centre distance that is a crash
    uav_radius: float = 0.5  # m, margin added to obstacle radii
    safe_distance: float = 10.0  # m, separation under which r_safety penalises
    arrival_radius: float = 5.0  # m
    sensing_radius: float = 50.0  # m
    overfly_margin: float = 5.0  # m: obstacles this far below a UAV rank last for its slots

    # Camera footprint radius = min(footprint_slope * altitude, footprint_cap), in m.
    footprint_slope: float = 1.0  # tan of the camera's half field of view (45 deg)
    footprint_cap: float = 15.0

    # Scenario generation (ranges are uniform).
    start_x: tuple = (10.0, 30.0)
    start_z: tuple = (10.0, 20.0)
    target_x: tuple = (170.0, 190.0)
    target_z: tuple = (5.0, 25.0)
    lane_margin: float = 20.0  # m kept free at the y-edges for starts and targets
    obstacle_x: tuple = (55.0, 145.0)
    obstacle_radius: tuple = (8.0, 18.0)
    obstacle_height: tuple = (15.0, 80.0)

    # Reward constants (see UAVEnv docstring for the formulas).
    reward_weights: jax.Array = struct.field(
        default_factory=lambda: jnp.array([1.0, 1.0, 1.0])
    )  # (alpha, beta, gamma) for (time, safety, coverage)
    time_cost: float = 0.005  # per flying UAV per step
    arrival_bonus: float = 1.0  # per UAV, once, on arrival
    progress_scale: float = 0.01  # per metre of progress toward the target
    separation_penalty: float = 0.05  # per pair per step at zero separation
    obstacle_safe_distance: float = 10.0  # m, gap to an obstacle under which r_safety penalises
    obstacle_penalty: float = 0.05  # per UAV and obstacle per step at zero gap
    crash_penalty: float = 2.0  # per UAV, once, on crash
    geofence_penalty: float = 0.05  # per UAV per step pushed back by the geofence


@struct.dataclass
class EnvState:
    """State of one episode. N UAVs, M obstacles, G x G coverage grid.

    pos (N, 3) m; vel (N, 3) m/s; target (N, 3) m; start (N, 3) m;
    arrived (N,) bool; crashed (N,) bool;
    obstacles (M, 4): centre x, centre y, radius, height (m), vertical cylinders on the ground;
    covered (G, G) bool: team coverage map, cell (i, j) spans x in [i, i+1)·cell, y in [j, j+1)·cell;
    t () int32: steps taken in this episode;
    vehicle: the state of a vehicle model the world flies instead of the point mass (e.g.
    `jaxuav.envs.crazyflow`'s quadrotors), None for the point mass (it adds no arrays then).
    """

    pos: jax.Array
    vel: jax.Array
    target: jax.Array
    start: jax.Array
    arrived: jax.Array
    crashed: jax.Array
    obstacles: jax.Array
    covered: jax.Array
    t: jax.Array
    vehicle: Any = None

    @property
    def flying(self) -> jax.Array:
        """(N,) bool: UAVs still in play."""
        return ~(self.arrived | self.crashed)
