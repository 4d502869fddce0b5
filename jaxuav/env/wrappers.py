"""Auto-reset with episode statistics; the raw env never resets itself."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxuav.env.types import EnvParams, EnvState


@struct.dataclass
class EpisodeStats:
    """Running totals of the current episode (scalars unless noted)."""

    returns: jax.Array  # () team return so far (sum of the per-step team reward)
    components: jax.Array  # (3,) sum of r_time, r_safety, r_coverage
    length: jax.Array  # () int32 steps
    crash_causes: jax.Array  # (3,) int32: ground, obstacle, UAV-UAV crashes so far
    min_separation: jax.Array  # () m, smallest separation between flying UAVs so far
    path_length: jax.Array  # (N,) m flown by each UAV
    arrival_step: jax.Array  # (N,) int32 step at which each UAV arrived, -1 if not (yet)
    fence_contacts: jax.Array  # () int32 UAV-steps pushed back by the geofence

    @classmethod
    def zero(cls, num_uavs: int) -> "EpisodeStats":
        return cls(returns=jnp.zeros(()), components=jnp.zeros(3), length=jnp.zeros((), jnp.int32),
                   crash_causes=jnp.zeros(3, jnp.int32),
                   min_separation=jnp.full((), jnp.inf, jnp.float32),
                   path_length=jnp.zeros(num_uavs), arrival_step=jnp.full(num_uavs, -1, jnp.int32),
                   fence_contacts=jnp.zeros((), jnp.int32))


@struct.dataclass
class AutoResetState:
    env_state: EnvState
    stats: EpisodeStats


class AutoResetWrapper:
    """Wraps an env with the jaxuav API; starts a new episode as soon as one ends.

    The wrapped env must provide reset, step, observe(state, params) -> obs and
    global_state(state, params), and keep `arrived` and `crashed` (N,) flags in its state (the
    episode statistics read them).

    step returns the new episode's first observation where an episode ended, and in info:
      "final_obs" (N, obs_size): the last observation of the episode that just ended (equal to
          the returned obs where none ended); use it to bootstrap values on truncation;
      "final_global_state" (N, global_state_size): the same for the critic's input;
      "global_state" (N, global_state_size): the critic's input for the returned obs;
      "episode_done" () bool: an episode ended at this step, and "episode" its statistics:
          return, components (3,), length, arrivals (fraction of UAVs at target), crashes
          (fraction crashed), crash_causes (3,) counts, coverage (fraction of the grid),
          success (every UAV arrived), min_separation (m), path_length (N,) m per UAV,
          arrival_step (N,) step of arrival or -1, fence_contacts (UAV-steps at the geofence).
          Valid where episode_done.
    plus everything the wrapped env puts in info.
    """

    def __init__(self, env):
        self.env = env

    def __getattr__(self, name):  # sizes and helpers of the wrapped env
        return getattr(self.env, name)

    def reset(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, AutoResetState]:
        obs, state = self.env.reset(key, params)
        return obs, AutoResetState(env_state=state, stats=EpisodeStats.zero(self.env.num_uavs))

    def global_state(self, state: AutoResetState, params: EnvParams) -> jax.Array:
        return self.env.global_state(state.env_state, params)

    def step(self, key: jax.Array, state: AutoResetState, action: jax.Array, params: EnvParams
             ) -> tuple[jax.Array, AutoResetState, jax.Array, jax.Array, dict[str, Any]]:
        k_step, k_reset = jax.random.split(key)
        obs, env_state, rew, done, info = self.env.step(k_step, state.env_state, action, params)
        s = state.stats
        crash_causes = jnp.stack([jnp.sum(info["crash_ground"]), jnp.sum(info["crash_obstacle"]),
                                  jnp.sum(info["crash_uav"])]).astype(jnp.int32)
        stats = EpisodeStats(
            returns=s.returns + rew[0],
            components=s.components + info["reward_components"][0],
            length=s.length + 1,
            crash_causes=s.crash_causes + crash_causes,
            min_separation=jnp.minimum(s.min_separation, info["min_separation"]),
            path_length=s.path_length + jnp.linalg.norm(env_state.pos - state.env_state.pos,
                                                        axis=-1),
            arrival_step=jnp.where(info["arrived_now"], s.length + 1, s.arrival_step),
            fence_contacts=s.fence_contacts + jnp.sum(info["fence"], dtype=jnp.int32),
        )
        episode_done = info["terminated"] | info["truncated"]
        info["final_obs"] = obs
        info["final_global_state"] = self.env.global_state(env_state, params)
        info["episode_done"] = episode_done
        info["episode"] = {
            "return": stats.returns,
            "components": stats.components,
            "length": stats.length,
            "arrivals": jnp.mean(env_state.arrived, dtype=jnp.float32),
            "crashes": jnp.mean(env_state.crashed, dtype=jnp.float32),
            "crash_causes": stats.crash_causes,
            "coverage": info["coverage"],
            "success": jnp.all(env_state.arrived),
            "min_separation": stats.min_separation,
            "path_length": stats.path_length,
            "arrival_step": stats.arrival_step,
            "fence_contacts": stats.fence_contacts,
        }
        # A fresh scenario is drawn on every step and kept only where an episode ended (vmap
        # turns any branch into a select). Observing the selected state once, instead of both
        # states, leaves the finished episode's observation to `final_obs`, which XLA drops
        # when the caller does not use it.
        _, reset_state = self.env.reset(k_reset, params)
        pick = lambda new, old: jax.lax.select(  # noqa: E731
            jnp.broadcast_to(episode_done, old.shape), new, old)
        env_state = jax.tree.map(pick, reset_state, env_state)
        stats = jax.tree.map(pick, EpisodeStats.zero(self.env.num_uavs), stats)
        obs = self.env.observe(env_state, params)
        # Same subexpression as obs for UAVEnv: XLA computes the observation once.
        info["global_state"] = self.env.global_state(env_state, params)
        return obs, AutoResetState(env_state=env_state, stats=stats), rew, done, info
