"""Auto-reset with episode statistics; the raw env never resets itself."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class EpisodeStats:
    """Running totals of the current episode."""

    returns: jax.Array  # () team return so far (sum of the per-step team reward)
    components: jax.Array  # (R,) sums of the unweighted reward components
    length: jax.Array  # () int32 steps
    metrics: dict  # the env's episode_metrics, reduced so far

    @classmethod
    def zero(cls, env) -> "EpisodeStats":
        return cls(returns=jnp.zeros(()), components=jnp.zeros(len(env.reward_components)),
                   length=jnp.zeros((), jnp.int32),
                   metrics={k: m.start() for k, m in env.episode_metrics.items()})


@struct.dataclass
class AutoResetState:
    env_state: Any
    stats: EpisodeStats


class AutoResetWrapper:
    """Wraps an env of the jaxuav contract (`jaxuav.env.protocol`); starts a new episode as
    soon as one ends.

    step returns the new episode's first observation where an episode ended, and in info:
      "final_obs" (N, obs_size): the last observation of the episode that just ended (equal to
          the returned obs where none ended); use it to bootstrap values on truncation;
      "final_global_state" (N, global_state_size): the same for the critic's input;
      "global_state" (N, global_state_size): the critic's input for the returned obs;
      "episode_done" () bool: an episode ended at this step, and "episode" its statistics:
          return, components (R,), length, arrivals (fraction of agents at their goal),
          crashes (fraction crashed), success (every agent arrived), and each of the env's
          episode_metrics by name. Valid where episode_done.
    plus everything the wrapped env puts in info.
    """

    def __init__(self, env):
        self.env = env

    def __getattr__(self, name):  # sizes and helpers of the wrapped env
        return getattr(self.env, name)

    def reset(self, key: jax.Array, params: Any) -> tuple[jax.Array, AutoResetState]:
        obs, state = self.env.reset(key, params)
        return obs, AutoResetState(env_state=state, stats=EpisodeStats.zero(self.env))

    def global_state(self, state: AutoResetState, params: Any) -> jax.Array:
        return self.env.global_state(state.env_state, params)

    def active(self, state: AutoResetState) -> jax.Array:
        return self.env.active(state.env_state)

    def step(self, key: jax.Array, state: AutoResetState, action: jax.Array, params: Any
             ) -> tuple[jax.Array, AutoResetState, jax.Array, jax.Array, dict[str, Any]]:
        """One env's step: `step_envs` on a batch of one (under an outer vmap the reset is
        computed on every step, as vmap turns its condition into a select)."""
        one = jax.tree.map(lambda x: x[None], (key, state, action))
        out = self.step_envs(*one, params)
        return jax.tree.map(lambda x: x[0], out)

    def step_envs(self, keys: jax.Array, state: AutoResetState, action: jax.Array, params: Any,
                  reset: bool = True
                  ) -> tuple[jax.Array, AutoResetState, jax.Array, jax.Array, dict[str, Any]]:
        """Step E envs at once: keys (E,), state and action with a leading axis E; returns
        like `step`, each with a leading axis E.

        Fresh scenarios are drawn and observed only on the steps where some episode ended
        (each env from its own reset key, so the result equals stepping each env alone, bit
        for bit); on the other steps the step's observation is returned as it is. With few
        envs most steps end no episode.
        reset=False starts no new episode: an env whose episode ended steps on in its final
        state, and its statistics keep counting (for callers that run each env's episode
        once and read its statistics where it first ended, as evaluation does)."""
        k_step, k_reset = jnp.moveaxis(jax.vmap(jax.random.split)(keys), 1, 0)
        obs, env_state, rew, done, info = jax.vmap(self.env.step, (0, 0, 0, None))(
            k_step, state.env_state, action, params)
        s = state.stats
        metrics = self.env.episode_metrics
        stats = EpisodeStats(
            returns=s.returns + rew[:, 0],
            components=s.components + info["reward_components"][:, 0],
            length=s.length + 1,
            metrics={k: jax.vmap(m.update)(s.metrics[k], info["metrics"][k])
                     for k, m in metrics.items()},
        )
        episode_done = info["terminated"] | info["truncated"]
        final_global_state = jax.vmap(self.env.global_state, (0, None))(env_state, params)
        info["final_obs"] = obs
        info["final_global_state"] = final_global_state
        info["episode_done"] = episode_done
        info["episode"] = {
            "return": stats.returns,
            "components": stats.components,
            "length": stats.length,
            "arrivals": jnp.mean(info["arrived"], axis=-1, dtype=jnp.float32),
            "crashes": jnp.mean(info["crashed"], axis=-1, dtype=jnp.float32),
            "success": jnp.all(info["arrived"], axis=-1),
            **stats.metrics,
        }

        def pick(new, old):
            return jnp.where(episode_done.reshape(-1, *[1] * (old.ndim - 1)), new, old)

        def start_new_episodes(_):
            _, fresh = jax.vmap(self.env.reset, (0, None))(k_reset, params)
            new_state = jax.tree.map(pick, fresh, env_state)
            # Observing the selected state once, instead of both states, leaves the finished
            # episode's observation to `final_obs`.
            return (new_state, jax.vmap(self.env.observe, (0, None))(new_state, params),
                    jax.vmap(self.env.global_state, (0, None))(new_state, params))

        if not reset:
            info["global_state"] = final_global_state
            return obs, AutoResetState(env_state=env_state, stats=stats), rew, done, info
        env_state, obs, global_state = jax.lax.cond(
            jnp.any(episode_done), start_new_episodes,
            lambda _: (env_state, obs, final_global_state), None)
        zero = jax.vmap(lambda _: EpisodeStats.zero(self.env))(episode_done)
        stats = jax.tree.map(pick, zero, stats)
        info["global_state"] = global_state
        return obs, AutoResetState(env_state=env_state, stats=stats), rew, done, info
