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

    # Intruders: non-cooperative traffic, read only by envs built with num_intruders > 0 (e.g.
    # UAV-dynamic-v0). Each is a vertical cylinder (its protected volume, from the ground up to
    # its height) that moves at a constant horizontal velocity and bounces off the ends of its
    # band in x and off the arena's sides in y; it is sensed, ray-cast and collided with like an
    # obstacle. Speed, heading, radius and height are drawn per intruder and scenario.
    intruder_x: tuple = (55.0, 145.0)  # m, the band the intruders fly in (x)
    intruder_speed: tuple = (3.0, 6.0)  # m/s
    intruder_heading: float = 30.0  # deg: headings are drawn within this of +y or -y (crossing)
    intruder_radius: tuple = (4.0, 6.0)  # m
    intruder_height: tuple = (60.0, 60.0)  # m (the ceiling: it cannot be overflown)

    # Sensor faults, read only by envs built with sensor_faults=True (e.g. UAV-noisy-v0); all
    # off by default, and then the observation is exactly the fault-free one.
    # Gaussian noise, standard deviations in SI units, drawn anew every step for every UAV:
    noise_own_pos: float = 0.0  # m on the own position (so also on the vector to the target)
    noise_own_vel: float = 0.0  # m/s on the own velocity
    noise_neighbour_pos: float = 0.0  # m on each neighbour's relative position
    noise_neighbour_vel: float = 0.0  # m/s on each neighbour's relative velocity
    noise_obstacle_pos: float = 0.0  # m on each obstacle's axis position (horizontal)
    noise_obstacle_vel: float = 0.0  # m/s on each observed obstacle velocity (moving worlds)
    noise_ray: float = 0.0  # m on each range ray's free distance
    # Dropout: each neighbour slot, obstacle slot and range ray is missing with this probability
    # per step (zeroed and flagged missing).
    dropout_neighbour: float = 0.0
    dropout_obstacle: float = 0.0
    dropout_ray: float = 0.0
    # The observation a UAV acts on is the one sensed obs_delay steps ago (0: the current one);
    # at most the env's max_delay. Before obs_delay steps have passed it is the first one.
    obs_delay: int = 0

    # Reward constants (see UAVEnv docstring for the formulas).
    reward_weights: jax.Array = struct.field(
        default_factory=lambda: jnp.array([1.0, 1.0, 1.0])
    )  # (alpha, beta, gamma) for (time, safety, coverage)
    time_cost: float = 0.005  # per flying UAV per step
    arrival_bonus: float = 1.0  # per UAV, once, on arrival
    progress_scale: float = 0.01  # per metre of progress toward the target
    # Which objective the progress term belongs to: r_safety (False, the paper's grouping and
    # the default) or r_time (True). With it in r_safety every safety weight also pulls the UAVs
    # home, so "safe and coverage first" cannot be asked for; with the default weights (1, 1, 1)
    # the reward's sum is the same either way.
    progress_in_time: bool = False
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
    obstacles (M + I, 4): centre x, centre y, radius, height (m), vertical cylinders on the
        ground; the last I are the intruders (they move, see intruder_vel);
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
    intruder_vel: Any = None  # (I, 2) m/s of the intruders, obstacles[M:]; None: I = 0
    sensor_key: Any = None  # uint32 key data the sensor faults of this episode are drawn from
    obs_history: Any = None  # (D + 1, N, O) observations as sensed, now first: [j] is the one
    #   of j steps ago (D = max_delay); None when D = 0

    @property
    def buildings(self) -> jax.Array:
        """(M, 4) the obstacles that stand still: all but the intruders."""
        if self.intruder_vel is None:
            return self.obstacles
        return self.obstacles[:self.obstacles.shape[0] - self.intruder_vel.shape[0]]

    @property
    def flying(self) -> jax.Array:
        """(N,) bool: UAVs still in play."""
        return ~(self.arrived | self.crashed)
