"""A second, small env on the same contract: N point masses in 2D meet at a common point.

It shares no code with `UAVEnv` and has another action size (2) and other reward components
(2), so it shows what an env must provide to train with jaxuav (see `jaxuav.env.protocol`).

Each agent starts at a random point of a square arena and must reach the meeting point (drawn
per episode, seen by everyone) within `meet_radius`; leaving the arena is a crash. Observation
(N, 6 + 2 (N - 1)): own position / L, own velocity / v_max, vector to the meeting point / L,
then the positions of the other agents relative to this one / L (L = arena side, m). Action
(N, 2) in [-1, 1]: acceleration per axis times `max_accel` (m/s^2). Team reward, the same for
every agent: w_time r_time + w_progress r_progress with
r_time = mean_i(-time_cost active_i + arrival_bonus arrived_now_i) and
r_progress = progress_scale mean_i(d_i - d_i') (metres of approach to the meeting point).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxuav.env.protocol import ArraySpec, EpisodeMetric


@struct.dataclass
class RendezvousParams:
    arena_size: float = 100.0  # m
    dt: float = 0.5  # s
    max_steps: int = 100
    max_accel: float = 2.0  # m/s^2
    max_speed: float = 5.0  # m/s
    meet_radius: float = 5.0  # m
    time_cost: float = 0.01
    arrival_bonus: float = 1.0
    progress_scale: float = 0.02  # per metre
    reward_weights: jax.Array = struct.field(default_factory=lambda: jnp.ones(2))


@struct.dataclass
class RendezvousState:
    pos: jax.Array  # (N, 2) m
    vel: jax.Array  # (N, 2) m/s
    meet: jax.Array  # (2,) m
    arrived: jax.Array  # (N,) bool
    crashed: jax.Array  # (N,) bool
    t: jax.Array  # () int32


class RendezvousEnv:
    reward_components = ("time", "progress")
    action_size = 2

    def __init__(self, num_agents: int = 3):
        if not isinstance(num_agents, int) or num_agents < 1:
            raise ValueError(f"num_agents: must be an integer >= 1, got {num_agents!r}")
        self.num_agents = num_agents
        self.episode_metrics = {
            "final_distance": EpisodeMetric("last", logged=True),  # m, mean over agents
        }

    def __eq__(self, other):  # a pure function of its shapes: equal shapes, same env
        return type(other) is type(self) and other.num_agents == self.num_agents

    def __hash__(self):
        return hash((type(self).__name__, self.num_agents))

    def __repr__(self) -> str:  # every static size: what its programs are traced from
        return f"RendezvousEnv(num_agents={self.num_agents})"

    @property
    def default_params(self) -> RendezvousParams:
        return RendezvousParams()

    @property
    def obs_size(self) -> int:
        return 6 + 2 * (self.num_agents - 1)

    @property
    def global_state_size(self) -> int:
        return self.num_agents * self.obs_size + self.num_agents

    def observation_spec(self, params) -> ArraySpec:
        return ArraySpec((self.num_agents, self.obs_size))

    def action_spec(self, params) -> ArraySpec:
        return ArraySpec((self.num_agents, self.action_size), low=-1.0, high=1.0)

    def global_state_spec(self, params) -> ArraySpec:
        return ArraySpec((self.num_agents, self.global_state_size))

    def check_params(self, params: RendezvousParams) -> list[str]:
        """Problems with params, each "field: ..."; empty if none."""
        problems = [f"{key}: must be > 0, got {float(getattr(params, key)):g}"
                    for key in ("arena_size", "dt", "max_accel", "max_speed", "meet_radius")
                    if not float(getattr(params, key)) > 0]
        if int(params.max_steps) < 1:
            problems.append(f"max_steps: episode length must be >= 1, got {params.max_steps}")
        w = [float(x) for x in jnp.ravel(params.reward_weights)]
        if len(w) != 2 or not (all(x >= 0 for x in w) and any(x > 0 for x in w)):
            problems.append(f"reward_weights: two weights >= 0, not all zero, got {w}")
        return problems

    def reset(self, key: jax.Array, params: RendezvousParams):
        k_pos, k_meet = jax.random.split(key)
        side = params.arena_size
        pos = jax.random.uniform(k_pos, (self.num_agents, 2), minval=0.1 * side,
                                 maxval=0.9 * side)
        meet = jax.random.uniform(k_meet, (2,), minval=0.3 * side, maxval=0.7 * side)
        none = jnp.zeros(self.num_agents, bool)
        state = RendezvousState(pos=pos, vel=jnp.zeros_like(pos), meet=meet, arrived=none,
                                crashed=none, t=jnp.zeros((), jnp.int32))
        return self.observe(state, params), state

    def active(self, state: RendezvousState) -> jax.Array:
        return ~(state.arrived | state.crashed)

    def observe(self, state: RendezvousState, params: RendezvousParams) -> jax.Array:
        side = params.arena_size
        others = state.pos[None, :, :] - state.pos[:, None, :]  # (N, N, 2)
        keep = ~np.eye(self.num_agents, dtype=bool)  # static: every other agent
        others = others[keep].reshape(self.num_agents, -1)  # (N, 2 (N - 1))
        return jnp.concatenate([state.pos / side, state.vel / params.max_speed,
                                (state.meet - state.pos) / side, others / side], -1)

    def global_state(self, state: RendezvousState, params: RendezvousParams) -> jax.Array:
        joint = jnp.broadcast_to(self.observe(state, params).reshape(1, -1),
                                 (self.num_agents, self.num_agents * self.obs_size))
        return jnp.concatenate([joint, jnp.eye(self.num_agents)], -1)

    def step(self, key: jax.Array, state: RendezvousState, action: jax.Array,
             params: RendezvousParams) -> tuple[jax.Array, RendezvousState, jax.Array,
                                                jax.Array, dict[str, Any]]:
        flying = self.active(state)
        accel = jnp.clip(jnp.nan_to_num(action), -1.0, 1.0) * params.max_accel
        vel = state.vel + accel * params.dt
        speed = jnp.linalg.norm(vel, axis=-1, keepdims=True)
        vel = vel * jnp.minimum(1.0, params.max_speed / jnp.maximum(speed, 1e-9))
        pos = jnp.where(flying[:, None], state.pos + vel * params.dt, state.pos)
        outside = jnp.any((pos < 0.0) | (pos > params.arena_size), axis=-1)
        crashed_now = flying & outside
        d_before = jnp.linalg.norm(state.meet - state.pos, axis=-1)
        d_after = jnp.linalg.norm(state.meet - pos, axis=-1)
        arrived_now = flying & ~crashed_now & (d_after < params.meet_radius)
        r_time = jnp.mean(-params.time_cost * flying + params.arrival_bonus * arrived_now)
        r_progress = params.progress_scale * jnp.mean(jnp.where(flying, d_before - d_after, 0.0))
        parts = jnp.stack([r_time, r_progress])
        new = state.replace(pos=pos, vel=jnp.where((flying & ~arrived_now)[:, None], vel, 0.0),
                            arrived=state.arrived | arrived_now,
                            crashed=state.crashed | crashed_now, t=state.t + 1)
        terminated = ~jnp.any(self.active(new))
        truncated = (new.t >= params.max_steps) & ~terminated
        done = ~self.active(new) | terminated | truncated
        n = self.num_agents
        info = {"reward_components": jnp.broadcast_to(parts, (n, 2)), "terminated": terminated,
                "truncated": truncated, "arrived": new.arrived, "crashed": new.crashed,
                "metrics": {"final_distance": jnp.mean(d_after)}}
        reward = jnp.broadcast_to(jnp.dot(params.reward_weights, parts), (n,))
        return self.observe(new, params), new, reward, done, info
