"""Auto-reset with episode statistics; the raw env never resets itself."""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxuav.env.wrapper import Wrapper


@functools.partial(jax.jit, static_argnums=(0, 1))
def _env_call(env, method: str, *args):
    """env.method(*args) as a nested program, traced once per process for each equal env and
    argument shapes: every training and evaluation program of an env (other networks, other
    parameter values) reuses the trace instead of tracing the env's Python again. XLA inlines
    the call, so the compiled program is the one traced inline."""
    return getattr(env, method)(*args)


def _hashable(env) -> bool:
    try:
        hash(env)
    except TypeError:
        return False
    return True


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


class AutoResetWrapper(Wrapper):
    """Wraps an env of the jaxuav contract (`jaxuav.env.protocol`); starts a new episode as
    soon as one ends.

    step returns the new episode's first observation where an episode ended, and in info:
      "final_obs" (N, obs_size): the last observation of the episode that just ended (equal to
          the returned obs, to float rounding, where none ended); use it to bootstrap values on
          truncation;
      "final_global_state" (N, global_state_size): the same for the critic's input;
      "global_state" (N, global_state_size): the critic's input for the returned obs;
      "episode_done" () bool: an episode ended at this step, and "episode" its statistics:
          return, components (R,), length, arrivals (fraction of agents at their goal),
          crashes (fraction crashed), success (every agent arrived), and each of the env's
          episode_metrics by name. Valid where episode_done.
    plus everything the wrapped env puts in info.
    """

    @functools.cached_property
    def _shares_traces(self) -> bool:
        return _hashable(self.env)

    def _env(self, method: str, *args):
        """self.env.method(*args), through `_env_call` where the env is hashable (a value)."""
        if self._shares_traces:
            return _env_call(self.env, method, *args)
        return getattr(self.env, method)(*args)

    def reset(self, key: jax.Array, params: Any) -> tuple[jax.Array, AutoResetState]:
        obs, state = self._env("reset", key, params)
        return obs, AutoResetState(env_state=state, stats=EpisodeStats.zero(self.env))

    def global_state(self, state: AutoResetState, params: Any) -> jax.Array:
        return self._env("global_state", state.env_state, params)

    def active(self, state: AutoResetState) -> jax.Array:
        return self.env.active(state.env_state)

    def step(self, key: jax.Array, state: AutoResetState, action: jax.Array, params: Any,
             reset: bool = True
             ) -> tuple[jax.Array, AutoResetState, jax.Array, jax.Array, dict[str, Any]]:
        """One env's step. reset=False starts no new episode: where the episode ended, the
        env steps on in its final state and its statistics keep counting (for callers that
        run each env's episode once and read its statistics where it first ended, as
        evaluation does: no scenario is drawn or observed after the first)."""
        obs, stepped, rew, done, info, k_reset = self._advance(key, state, action, params)
        if not reset:
            info["global_state"] = info["final_global_state"]
            return obs, stepped, rew, done, info
        new = self._restart(k_reset, stepped, info["episode_done"], params)
        return self._observed(new, rew, done, info, params)

    def step_envs(self, keys: jax.Array, state: AutoResetState, action: jax.Array, params: Any,
                  reset: bool = True
                  ) -> tuple[jax.Array, AutoResetState, jax.Array, jax.Array, dict[str, Any]]:
        """`step` of E envs at once: keys (E,), state and action with a leading axis E.

        The same steps as `step` of each env, with the same keys, so the same scenarios; but
        the fresh scenarios are drawn only on steps where some env's episode ended (a
        batch-level lax.cond, which vmap of `step` would turn into a select computing both):
        at 16 envs drawing them on every step was half the cost of an env step."""
        if not reset:
            return jax.vmap(functools.partial(self.step, reset=False), (0, 0, 0, None))(
                keys, state, action, params)
        obs, stepped, rew, done, info, k_reset = jax.vmap(self._advance, (0, 0, 0, None))(
            keys, state, action, params)
        ended = info["episode_done"]
        new = jax.lax.cond(
            jnp.any(ended),
            lambda s: jax.vmap(self._restart, (0, 0, 0, None))(k_reset, s, ended, params),
            lambda s: s, stepped)
        return jax.vmap(self._observed, (0, 0, 0, 0, None))(new, rew, done, info, params)

    def _advance(self, key: jax.Array, state: AutoResetState, action: jax.Array, params: Any):
        """The env's step and the episode's statistics, without a reset; and the key of the
        scenario that follows where the episode ended."""
        k_step, k_reset = jax.random.split(key)
        obs, env_state, rew, done, info = self._env("step", k_step, state.env_state, action,
                                                       params)
        s = state.stats
        stats = EpisodeStats(
            returns=s.returns + rew[0],
            components=s.components + info["reward_components"][0],
            length=s.length + 1,
            metrics={k: m.update(s.metrics[k], info["metrics"][k])
                     for k, m in self.env.episode_metrics.items()},
        )
        episode_done = info["terminated"] | info["truncated"]
        info["final_obs"] = obs
        info["final_global_state"] = self._env("global_state", env_state, params)
        info["episode_done"] = episode_done
        info["episode"] = {
            "return": stats.returns,
            "components": stats.components,
            "length": stats.length,
            "arrivals": jnp.mean(info["arrived"], dtype=jnp.float32),
            "crashes": jnp.mean(info["crashed"], dtype=jnp.float32),
            "success": jnp.all(info["arrived"]),
            **stats.metrics,
        }
        return obs, AutoResetState(env_state=env_state, stats=stats), rew, done, info, k_reset

    def _restart(self, key: jax.Array, state: AutoResetState, episode_done: jax.Array,
                 params: Any) -> AutoResetState:
        """A fresh scenario from key where episode_done, else state unchanged."""
        _, reset_state = self._env("reset", key, params)
        pick = lambda new, old: jax.lax.select(  # noqa: E731
            jnp.broadcast_to(episode_done, old.shape), new, old)
        return AutoResetState(env_state=jax.tree.map(pick, reset_state, state.env_state),
                              stats=jax.tree.map(pick, EpisodeStats.zero(self.env), state.stats))

    def _observed(self, state: AutoResetState, rew, done, info, params: Any):
        """The step's outputs with the observation of state (observed once: the finished
        episode's observation is `final_obs`, which XLA drops when the caller does not use
        it)."""
        obs = self._env("observe", state.env_state, params)
        # Same subexpression as obs for UAVEnv: XLA computes the observation once.
        info["global_state"] = self._env("global_state", state.env_state, params)
        return obs, state, rew, done, info
