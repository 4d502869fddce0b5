"""The pure-functional 3D multi-UAV environment."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from jaxuav.envs.uav import coverage, dynamics, generator, reward, sensing
from jaxuav.envs.uav.obs_layout import ObsLayout
from jaxuav.envs.uav.sensing import DROPOUT_FIELDS, NOISE_FIELDS
from jaxuav.env.protocol import ArraySpec, EpisodeMetric
from jaxuav.envs.uav.types import EnvParams, EnvState

# Per-episode statistics the auto-reset wrapper keeps (see EpisodeMetric); the logged ones are
# also columns of metrics.jsonl.
EPISODE_METRICS = {
    "crash_ground": EpisodeMetric("sum", dtype="int32", logged=True),  # UAVs crashed, by cause
    "crash_obstacle": EpisodeMetric("sum", dtype="int32", logged=True),
    "crash_uav": EpisodeMetric("sum", dtype="int32", logged=True),
    "coverage": EpisodeMetric("last", logged=True),  # fraction of the grid covered
    "min_separation": EpisodeMetric("min"),  # m between flying UAVs (inf if never two)
    "fence_contacts": EpisodeMetric("sum", dtype="int32"),  # UAV-steps at the geofence
}


# The constructor's arguments (they fix array shapes and which code is traced) and the least
# value of each; a bool is a switch.
SHAPES = {"num_uavs": 1, "num_obstacles": 0, "grid_size": 1, "num_neighbours": 0,
          "num_obstacles_observed": 0, "patch_half": 0, "num_rays": 0, "num_intruders": 0,
          "sensor_faults": False, "max_delay": 0}


def _shape_problem(name: str, value) -> str | None:
    least = SHAPES[name]
    if isinstance(least, bool):
        return None if isinstance(value, bool) else f"{name}: must be true or false, got {value!r}"
    if not isinstance(value, int) or isinstance(value, bool) or value < least:
        return f"{name}: must be an integer >= {least}, got {value!r}"
    return None


class UAVEnv:
    """N UAVs fly to their own targets past cylindrical obstacles, covering the ground on the way.

    A Dec-POMDP; every method is a pure function of its arguments (jit, vmap and scan work).
    The constructor takes only the integers that fix array shapes; physical numbers live in
    `EnvParams` (`env.default_params`) and can change without recompiling.

    Shapes: N = num_uavs, M = num_obstacles, G = grid_size, K = num_neighbours,
    L = num_obstacles_observed, P = 2 * patch_half + 1, R = num_rays, I = num_intruders,
    D = max_delay. Three arguments switch on the moving, faulty world (all off by default, and
    then the program is the static, fault-free one, bit for bit):
      num_intruders  I moving cylinders after the M buildings (see "Intruders" below);
      sensor_faults  the sensor noise and dropout of params (noise_*, dropout_*) may be set,
                     and the observation carries missing flags;
      max_delay      params.obs_delay may be up to D steps (a history of D + 1 observations
                     is kept in the state).

    Observation (N, obs_size) float32, obs_size = 14 + 7 K + 6 L + P^2 + R (94 by default),
    independent of N; + 2 L with intruders (each obstacle slot's velocity), + K + L + R with
    sensor_faults (the missing flags). `ObsLayout` (env.obs_layout) defines the layout: its
    slices, encode and decode are the definition, and the indices and sizes below are checked
    against it by the tests. For each UAV, in order:
      [0:3]   own position: x / (S/2) - 1, y / (S/2) - 1, z / (H/2) - 1  (S arena side, H ceiling)
      [3:6]   own velocity: vx / v_h, vy / v_h, vz / v_v  (speed limits)
      [6:9]   vector to own target, scaled like the position: dx / (S/2), dy / (S/2), dz / (H/2)
      [9:12]  unit vector to own target
      [12]    distance to own target / S
      [13]    fraction of the episode left: 1 - t / max_steps
      then K neighbour slots, nearest first, each 7 numbers: position of the other UAV relative to
              this one / sensing radius (3), relative velocity / v_h (3), visible (1). Only other
              UAVs still flying and within the sensing radius (3D distance) are visible; empty
              slots are all zero.
      then L obstacle slots, nearest surface first, each 6 numbers: horizontal vector to the
              nearest point of the cylinder's surface / sensing radius (2), signed horizontal
              distance to the surface / sensing radius (1, negative inside), obstacle height minus
              own altitude / H (1), obstacle radius / sensing radius (1), visible (1). Visible
              means the surface is within the sensing radius horizontally. Slots are ranked by
              surface distance, except that obstacles whose top is more than overfly_margin
              below the UAV come after all taller ones (they cannot be hit without descending).
              Over an obstacle (negative distance) the vector points away from its axis.
      then P x P cells of the team coverage map centred on the UAV's cell (row-major in x, y):
              1 = covered or outside the arena, 0 = still to cover.
      then R range rays: the free horizontal distance / sensing radius along the world-frame
              headings 2 pi k / R (k = 0: +x, counter-clockwise), to the first cylinder the UAV
              is below the top of (radius grown by uav_radius) or to a side wall; 1 = nothing
              within the sensing radius, 0 = touching or over a taller obstacle's footprint.
      With intruders, each obstacle slot has 8 numbers: the 6 above, then the obstacle's
              horizontal velocity / v_h (2; 0 for a building).
      With sensor_faults, each neighbour and obstacle slot ends with a missing flag (1 = its
              return was dropped this step: every other number of the slot is 0), and R ray
              flags follow the rays (1 = dropped: the ray reads 0).

    Sensor faults (params, with sensor_faults): Gaussian noise, drawn anew each step, on the
    own position (noise_own_pos m, so also on the vector to the target) and velocity
    (noise_own_vel m/s), on each neighbour slot's relative position and velocity, on each
    obstacle's axis position as the UAV sees it (so on every number derived from it) and on
    its velocity, and on each ray's free distance (clipped to [0, sensing radius]); dropout of
    each neighbour slot, obstacle slot and ray with its probability. The faults of a step are
    drawn from the episode's key folded with t, so a state always gives the same observation:
    the centralised critic's global state is the joint observation as the UAVs sensed it.
    Delay (max_delay > 0): every UAV acts on the observation sensed obs_delay steps ago (the
    first one until obs_delay steps have passed).

    Intruders (num_intruders > 0): obstacles[M:], vertical cylinders (ground to their height,
    the protected volume of non-cooperative traffic) drawn per scenario anywhere in the band
    intruder_x, with radius, height and speed from their ranges and a heading within
    intruder_heading degrees of +y or -y; each moves at constant velocity, reflected at the
    ends of intruder_x and at y = 0 and S. They are sensed, ray-cast, penalised in r_safety and
    collided with as obstacles are, the collision taken over the step in the intruder's own
    frame (crash cause "crash_intruder", a metric of its own). They may pass through buildings.

    Action (N, 3) float32 in [-1, 1]: acceleration command per axis, times `max_accel`. Non-finite
    entries are replaced by 0 and out-of-range ones clipped; both are counted in
    info["action_nonfinite"] and info["action_clipped"]. Actions of UAVs no longer flying are
    ignored.

    Dynamics per step (dt s): v' = limit(v + (max_accel * a + wind) dt), p' = p + v' dt, where
    limit clips the horizontal speed norm to max_speed_h and |vz| to max_speed_v, and wind is
    wind_mean + wind_std * N(0, I) (m/s^2). The geofence clamps p' to [0, S]^2 x [0, H] and zeroes
    the velocity along a clamped axis; touching a side wall or the ceiling is a geofence contact.

    Events (checked for UAVs flying at the start of the step):
      crash, ground: the unclamped altitude z' <= 0;
      crash, obstacle: at the point of the step p -> p' closest to a cylinder's axis, the
              horizontal distance < its radius + uav_radius and the altitude < its height (so a
              UAV above a low obstacle is safe, and a fast one cannot cut a corner);
      crash, UAV-UAV: two flying UAVs' closest approach during the step < collision_distance
              (both crash);
      arrival: not crashed and the closest approach of the step's segment to the own target
              < arrival_radius. An arrived UAV lands: it stops, stays put and leaves play
              (no longer observed, collided with or covering). A crashed UAV stays put too.
    The episode terminates when no UAV is flying and truncates when t reaches max_steps.

    Team reward, the same for every UAV: reward = alpha r_time + beta r_safety + gamma r_coverage
    with (alpha, beta, gamma) = reward_weights; each component is a mean over the N UAVs:
      r_time     = (1/N) sum_i [ -time_cost * flying_i + arrival_bonus * arrived_now_i ]
                   (+ the progress term below where progress_in_time)
      r_safety   = (1/N) [ progress_scale * sum_i (d_i - d_i')          (progress toward targets,
                                                              unless progress_in_time)
                         - separation_penalty * sum_{i<j} max(0, 1 - d_ij / safe_distance)
                         - obstacle_penalty * sum_{i,m} max(0, 1 - g_im / obstacle_safe_distance)
                         - crash_penalty * #crashed_now - geofence_penalty * #fence contacts ]
                   where d_i is the distance to the own target, d_ij the separation of two
                   UAVs flying at the start of the step, and g_im the horizontal gap between
                   UAV i's step and the grown surface of obstacle m where the UAV is below its
                   top (at the point of the step closest to the obstacle, as for crashes);
      r_coverage = (cells covered for the first time this step) / G^2.
    Defaults: time_cost 0.005, arrival_bonus 1, progress_scale 0.01 /m, separation_penalty 0.05,
    safe_distance 10 m, obstacle_penalty 0.05, obstacle_safe_distance 10 m, crash_penalty 2,
    geofence_penalty 0.05, weights (1, 1, 1).

    Coverage: a flying UAV covers every cell whose centre lies within its camera footprint,
    radius min(footprint_slope * z, footprint_cap) m on the ground (45 deg half-angle, capped at
    15 m by default), so altitude trades coverage against the climb.

    step returns (obs, state, reward (N,), done (N,), info). done_i = UAV i no longer flying, or
    the episode is over. info: "reward_components" (N, 3); "terminated", "truncated" () bool;
    "arrived", "crashed" (N,) bool (status after the step); "arrived_now", "crash_ground",
    "crash_obstacle", "crash_uav", "fence" (N,) bool (events of this step); "coverage" ()
    fraction of the grid covered; "action_nonfinite", "action_clipped" (N,) int32;
    "min_separation" () m between UAVs flying at the start of the step (inf if fewer than two);
    "metrics": the per-step values of `episode_metrics` (see `jaxuav.env.protocol`), plus
    "path_length" (N,) m flown and "arrival_step" (N,) step of arrival (-1: not arrived).
    """

    reward_components = ("time", "safety", "coverage")

    def __init__(self, num_uavs: int = 4, num_obstacles: int = 8, grid_size: int = 20,
                 num_neighbours: int = 3, num_obstacles_observed: int = 3, patch_half: int = 2,
                 num_rays: int = 16, num_intruders: int = 0, sensor_faults: bool = False,
                 max_delay: int = 0):
        shapes = {k: v for k, v in locals().items() if k in SHAPES}
        problems = [p for p in (_shape_problem(k, v) for k, v in shapes.items()) if p]
        if problems:  # one per line, each naming its argument
            raise ValueError("\n".join(problems))
        self.num_uavs = num_uavs
        self.num_obstacles = num_obstacles
        self.grid_size = grid_size
        self.num_neighbours = num_neighbours
        self.num_obstacles_observed = num_obstacles_observed
        self.patch_half = patch_half
        self.num_rays = num_rays
        self.num_intruders = num_intruders
        self.sensor_faults = sensor_faults
        self.max_delay = max_delay
        self.episode_metrics = {
            **EPISODE_METRICS,
            "path_length": EpisodeMetric("sum", (num_uavs,)),  # m flown per UAV
            "arrival_step": EpisodeMetric("max", (num_uavs,), "int32", initial=-1),
        }
        if num_intruders:
            self.episode_metrics["crash_intruder"] = EpisodeMetric("sum", dtype="int32",
                                                                   logged=True)

    def _shapes(self) -> tuple[int, ...]:
        return tuple(getattr(self, name) for name in SHAPES)

    # A pure function of its shapes: envs with equal shapes are the same env, so a jitted
    # function that takes the env as a static argument compiles once for all of them.
    def __eq__(self, other) -> bool:
        return type(other) is type(self) and other._shapes() == self._shapes()

    def __hash__(self) -> int:
        return hash((type(self).__name__, self._shapes()))

    def __repr__(self) -> str:
        shapes = ", ".join(f"{k}={getattr(self, k)}" for k in SHAPES)
        return f"{type(self).__name__}({shapes})"

    # ----------------------------------------------------------------------------------- sizes
    @property
    def default_params(self) -> EnvParams:
        return EnvParams()

    @property
    def obs_layout(self) -> ObsLayout:
        """Where each block of an observation lies; encodes, decodes and sizes it."""
        return ObsLayout(self.num_neighbours, self.num_obstacles_observed, self.patch_half,
                         self.num_rays, obstacle_velocity=self.num_intruders > 0,
                         sensor_faults=self.sensor_faults)

    @property
    def obs_size(self) -> int:
        return self.obs_layout.size

    @property
    def action_size(self) -> int:
        return 3

    @property
    def global_state_size(self) -> int:
        return self.num_uavs * (self.obs_size + 2) + self.num_uavs

    @property
    def num_agents(self) -> int:
        return self.num_uavs

    def observation_spec(self, params: EnvParams) -> ArraySpec:
        return ArraySpec((self.num_uavs, self.obs_size))

    def action_spec(self, params: EnvParams) -> ArraySpec:
        return ArraySpec((self.num_uavs, self.action_size), low=-1.0, high=1.0)

    def global_state_spec(self, params: EnvParams) -> ArraySpec:
        return ArraySpec((self.num_uavs, self.global_state_size))

    def active(self, state: EnvState) -> jax.Array:
        return state.flying

    def check_params(self, params: EnvParams) -> list[str]:
        """Problems with params for this env's shapes, each "field: ..."; empty if none."""
        problems = []

        def need(ok, message: str):
            if not ok:
                problems.append(message)

        need(int(params.max_steps) >= 1,
             f"max_steps: episode length must be >= 1, got {params.max_steps}")
        w = [float(x) for x in jnp.ravel(params.reward_weights)]
        need(len(w) == len(self.reward_components),
             f"reward_weights: expected a list of {len(self.reward_components)} numbers, "
             f"got {w}")
        need(all(x >= 0 for x in w) and any(x > 0 for x in w),
             f"reward_weights: (alpha, beta, gamma) must be >= 0 and not all zero, got {w}")
        for key in ("dt", "arena_size", "ceiling", "max_accel", "max_speed_h", "max_speed_v",
                    "sensing_radius", "arrival_radius", "collision_distance", "safe_distance"):
            need(float(getattr(params, key)) > 0,
                 f"{key}: must be > 0, got {float(getattr(params, key)):g}")
        need(float(params.wind_std) >= 0, f"wind_std: must be >= 0, got {params.wind_std}")
        starts_in = float(params.start_x[1]) >= float(params.obstacle_x[0]) - float(
            params.obstacle_radius[1]) - float(params.uav_radius)
        targets_in = float(params.target_x[0]) <= float(params.obstacle_x[1]) + float(
            params.obstacle_radius[1]) + float(params.uav_radius)
        if self.num_obstacles and (starts_in or targets_in):
            problems.append("start_x, target_x: the start and target bands overlap the obstacle "
                            "band (obstacle_x widened by obstacle_radius): scenarios would not "
                            "be valid")
        return problems + self._intruder_problems(params) + self._sensor_problems(params)

    def _intruder_problems(self, params: EnvParams) -> list[str]:
        problems = []
        for key in ("intruder_speed", "intruder_radius", "intruder_height", "intruder_x"):
            lo, hi = (float(x) for x in getattr(params, key))
            if not 0 <= lo <= hi:
                problems.append(f"{key}: a range (low, high) with 0 <= low <= high, got "
                                f"({lo:g}, {hi:g})")
        if not 0 <= float(params.intruder_heading) <= 90:
            problems.append(f"intruder_heading: degrees from the y axis in [0, 90], got "
                            f"{float(params.intruder_heading):g}")
        x_lo, x_hi = (float(x) for x in params.intruder_x)
        if self.num_intruders and x_hi > float(params.arena_size):
            problems.append(f"intruder_x: the band must lie in the arena [0, "
                            f"{float(params.arena_size):g}] m, got ({x_lo:g}, {x_hi:g})")
        return problems

    def _sensor_problems(self, params: EnvParams) -> list[str]:
        problems = []
        faulty = []
        for key in NOISE_FIELDS:
            value = float(getattr(params, key))
            if not value >= 0:
                problems.append(f"{key}: a standard deviation must be >= 0, got {value:g}")
            faulty += [key] if value > 0 else []
        for key in DROPOUT_FIELDS:
            value = float(getattr(params, key))
            if not 0 <= value <= 1:
                problems.append(f"{key}: a probability must be in [0, 1], got {value:g}")
            faulty += [key] if value > 0 else []
        if faulty and not self.sensor_faults:
            problems.append(f"{', '.join(faulty)}: sensor faults need the env built with "
                            f"sensor_faults = true (env.sensor_faults; it adds the missing "
                            f"flags to the observation)")
        delay = params.obs_delay
        if not isinstance(delay, int) and not (hasattr(delay, "dtype") and delay.ndim == 0):
            problems.append(f"obs_delay: an integer number of steps, got {delay!r}")
        elif not 0 <= int(delay) <= self.max_delay:
            problems.append(f"obs_delay: {int(delay)} steps; this env holds at most "
                            f"max_delay = {self.max_delay} (env.max_delay), and it must be "
                            f">= 0")
        elif int(delay) >= int(params.max_steps):
            problems.append(f"obs_delay: {int(delay)} steps is not shorter than the episode "
                            f"(max_steps = {int(params.max_steps)})")
        return problems

    # ------------------------------------------------------------------------------------ api
    def reset(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        state = generator.generate(key, params, self.num_uavs, self.num_obstacles, self.grid_size,
                                   self.num_intruders)
        # The ground under the base is seen before take-off: it is covered, not paid for.
        covered, _ = coverage.update(state.covered, state.pos, jnp.ones(self.num_uavs, bool),
                                     params)
        state = state.replace(covered=covered)
        if self.sensor_faults:  # the faults of this episode come from its own key
            data = (jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
                    else key)
            state = state.replace(sensor_key=data)
        if self.max_delay:  # until max_delay steps have passed, the oldest is the first one
            sensed = sensing.observe(state, params, self.obs_layout)
            state = state.replace(obs_history=jnp.broadcast_to(
                sensed, (self.max_delay + 1,) + sensed.shape))
        return self.observe(state, params), state

    def observe(self, state: EnvState, params: EnvParams) -> jax.Array:
        """(N, obs_size): what each UAV acts on now, the observation sensed obs_delay steps
        ago (with this episode's sensor faults, if any)."""
        if state.obs_history is not None:
            return state.obs_history[params.obs_delay]
        return sensing.observe(state, params, self.obs_layout)

    def global_state(self, state: EnvState, params: EnvParams) -> jax.Array:
        """(N, global_state_size): joint observation + status of all UAVs, plus agent id."""
        return sensing.global_state_from_obs(self.observe(state, params), state)

    def gust(self, key: jax.Array, params: EnvParams) -> jax.Array:
        """(N, 3) m/s^2: the random part of one step's wind, wind_std * N(0, I)."""
        return jax.lax.cond(
            params.wind_std > 0,
            lambda k: params.wind_std * jax.random.normal(k, (self.num_uavs, 3)),
            lambda k: jnp.zeros((self.num_uavs, 3)),
            key)

    def fly(self, key: jax.Array, state: EnvState, accel: jax.Array, params: EnvParams
            ) -> tuple[dynamics.Motion, Any]:
        """One step of motion for the commanded acceleration accel (N, 3) m/s^2: the point mass
        (wind added). Returns the motion and the new `state.vehicle` (None here). A world that
        flies a vehicle model overrides this; everything else of the step is this class's."""
        accel = accel + params.wind_mean
        return dynamics.integrate(state.pos, state.vel, accel + self.gust(key, params),
                                  params), state.vehicle

    def step(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams
             ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, dict[str, Any]]:
        n = self.num_uavs
        clean = dynamics.sanitise_action(action)
        flying = state.flying

        motion, vehicle = self.fly(key, state, clean.action * params.max_accel, params)
        pos = jnp.where(flying[:, None], motion.pos, state.pos)

        # Events.
        rel0 = state.pos[None, :, :] - state.pos[:, None, :]
        rel1 = pos[None, :, :] - pos[:, None, :]
        closest = dynamics.closest_approach(rel0, rel1)  # (N, N)
        both = flying[:, None] & flying[None, :] & ~jnp.eye(n, dtype=bool)
        crash_uav = jnp.any(both & (closest < params.collision_distance), axis=-1)
        obstacles, intruder_vel = state.obstacles, state.intruder_vel
        gap = generator.obstacle_clearance(state.pos, pos, state.obstacles[:self.num_obstacles],
                                           params.uav_radius)
        crash_obstacle = jnp.any(gap < 0.0, axis=-1)
        crash_intruder = jnp.zeros(n, bool)
        if self.num_intruders:  # they move over the step too: the gap in each one's frame
            moved, intruder_vel = generator.move_intruders(
                obstacles[self.num_obstacles:], intruder_vel, params)
            gap_i = generator.moving_clearance(state.pos, pos, obstacles[self.num_obstacles:],
                                               moved, params.uav_radius)
            crash_intruder = jnp.any(gap_i < 0.0, axis=-1) & ~crash_obstacle
            gap = jnp.concatenate([gap, gap_i], -1)
            obstacles = jnp.concatenate([obstacles[:self.num_obstacles], moved], 0)
        crash_ground = motion.below_ground
        crashed_now = flying & (crash_ground | crash_obstacle | crash_intruder | crash_uav)
        if motion.lost is not None:  # a vehicle model's own losses (their causes: its info)
            crashed_now = crashed_now | (flying & motion.lost)
        to_target = dynamics.closest_approach(state.target - state.pos, state.target - pos)
        arrived_now = flying & ~crashed_now & (to_target < params.arrival_radius)

        covering = flying & ~crashed_now
        covered, new_cells = coverage.update(state.covered, pos, covering, params)

        d_before = dynamics.norm(state.target - state.pos)
        d_after = dynamics.norm(state.target - pos)
        separation = dynamics.norm(rel1, 1e-9)
        events = reward.StepEvents(
            was_flying=flying, arrived=arrived_now, crashed=crashed_now,
            fence=motion.fence & flying, progress=jnp.where(flying, d_before - d_after, 0.0),
            separation=separation, obstacle_gap=gap, new_cells=new_cells)
        parts = reward.components(events, params, self.grid_size ** 2)
        team_reward = reward.weighted(parts, params)

        new_state = state.replace(
            pos=pos,
            vel=jnp.where((flying & ~crashed_now & ~arrived_now)[:, None], motion.vel, 0.0),
            arrived=state.arrived | arrived_now,
            crashed=state.crashed | crashed_now,
            covered=covered,
            t=state.t + 1,
            vehicle=vehicle,
            obstacles=obstacles,
            intruder_vel=intruder_vel,
        )
        terminated = ~jnp.any(new_state.flying)
        truncated = (new_state.t >= params.max_steps) & ~terminated
        done = ~new_state.flying | terminated | truncated
        if self.max_delay:
            sensed = sensing.observe(new_state, params, self.obs_layout)
            new_state = new_state.replace(obs_history=jnp.concatenate(
                [sensed[None], state.obs_history[:-1]], 0))
        obs = self.observe(new_state, params)
        info = {
            "reward_components": jnp.broadcast_to(parts, (n, 3)),
            "terminated": terminated,
            "truncated": truncated,
            "arrived": new_state.arrived,
            "crashed": new_state.crashed,
            "arrived_now": arrived_now,
            "crash_ground": crashed_now & crash_ground,
            "crash_obstacle": crashed_now & crash_obstacle & ~crash_ground,
            "crash_uav": (crashed_now & crash_uav & ~crash_ground & ~crash_obstacle
                          & ~crash_intruder),
            "fence": events.fence,
            "coverage": jnp.mean(covered, dtype=jnp.float32),
            "action_nonfinite": clean.nonfinite,
            "action_clipped": clean.clipped,
            "min_separation": jnp.min(jnp.where(both, separation, jnp.inf)),
        }
        info["metrics"] = {
            "crash_ground": jnp.sum(info["crash_ground"]),
            "crash_obstacle": jnp.sum(info["crash_obstacle"]),
            "crash_uav": jnp.sum(info["crash_uav"]),
            "coverage": info["coverage"],
            "min_separation": info["min_separation"],
            "fence_contacts": jnp.sum(info["fence"]),
            "path_length": dynamics.norm(pos - state.pos),
            "arrival_step": jnp.where(arrived_now, new_state.t, -1),
        }
        if self.num_intruders:
            info["crash_intruder"] = crashed_now & crash_intruder & ~crash_ground
            info["metrics"]["crash_intruder"] = jnp.sum(info["crash_intruder"])
        return obs, new_state, jnp.broadcast_to(team_reward, (n,)), done, info
