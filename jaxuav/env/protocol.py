"""The multi-agent env contract: what the trainer, the auto-reset wrapper and evaluation use.

Any object with these members trains with `make_train(config, env=..., env_params=...)` and
evaluates with `rollout_stats`; registered (`jaxuav.registry`), it trains, evaluates and loads
through every command. Nothing else of an env is read. Functional, in the gymnax
style: state and params are explicit pytrees, every method is pure (jit, vmap and scan work),
and the constructor takes only the integers that fix array shapes. An env is a value: envs
that compare equal (and hash alike) must behave alike, and an env is never changed after it is
made, since the auto-reset wrapper traces the methods of equal envs once per process and
compiled programs are shared between equal envs (an env that is not hashable is traced anew in
every program).

Shapes: N = num_agents, O = obs_size, A = action_size, C = global_state_size,
R = len(reward_components).

    reset(key, params) -> (obs (N, O) float32, state)
    step(key, state, action (N, A), params) -> (obs, state, reward (N,), done (N,), info)
        action: float32, continuous within action_spec's bounds, or, where action_spec is
                categorical, each row one-hot over A choices (the env acts on its argmax)
        reward: the team reward, the same for every agent. jaxuav trains cooperative teams
                (MAPPO's centralised critic values the team): the rollout and the auto-reset
                wrapper read agent 0's entry, and info["reward_components"] likewise. An env
                whose agents are rewarded separately must give each agent the team's (mean)
                reward, as `from_jaxmarl` does; per-agent rewards are not supported.
        info holds at least:
          "terminated", "truncated"  () bool: the episode ended (truncated: by its time limit,
                                     so values bootstrap from the final observation);
          "reward_components"        (N, R) float32, unweighted, named by reward_components;
          "arrived", "crashed"       (N,) bool: agents that reached their goal / failed, so far;
          "metrics"                  {name: array} per-step values that the auto-reset wrapper
                                     reduces over the episode as `episode_metrics` declares.
    observe(state, params) -> (N, O)
    global_state(state, params) -> (N, C): the centralised critic's input
    active(state) -> (N,) bool: agents still in play (their actions matter)
    check_params(params) -> list[str]: problems with params for these shapes, each
                       "field: ..." (empty if none); a constructor raises ValueError with
                       one "argument: ..." problem per line
    default_params, num_agents, obs_size, action_size, global_state_size,
    reward_components (names), episode_metrics ({name: EpisodeMetric}),
    observation_spec(params), action_spec(params), global_state_spec(params) -> ArraySpec
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class ArraySpec:
    """Shape, dtype and elementwise bounds of an array (cf. gymnax spaces, Jumanji specs).

    categorical (action specs only): each row of the last axis is one-hot over its
    shape[-1] choices, a discrete action (cf. gymnax's Discrete, given one-hot so that every
    env's action stays a float (N, A) array); the trainer's actor is then a categorical
    distribution rather than a Gaussian."""

    shape: tuple[int, ...]
    dtype: str = "float32"
    low: float = -math.inf
    high: float = math.inf
    categorical: bool = False

    def contains(self, x) -> bool:
        x = np.asarray(x)
        return (x.shape == self.shape and x.dtype == np.dtype(self.dtype)
                and bool(np.all((x >= self.low) & (x <= self.high))))


@dataclass(frozen=True)
class EpisodeMetric:
    """How a per-step value in info["metrics"] becomes a per-episode one.

    reduce: "sum" (counts, distances), "min"/"max" (extremes), "last" (state at the end).
    initial: the value before the first step (default: 0 for sum and last, +inf / -inf, or the
    integer extremes, for min / max). logged: also logged per update during training (scalars
    only; the rest is reported by evaluation).
    """

    reduce: Literal["sum", "min", "max", "last"]
    shape: tuple[int, ...] = ()
    dtype: str = "float32"
    initial: float | None = None
    logged: bool = False

    def start(self) -> jax.Array:
        if self.initial is not None:
            value = self.initial
        elif self.reduce in ("sum", "last"):
            value = 0
        else:
            big = np.iinfo(self.dtype).max if np.issubdtype(self.dtype, np.integer) else np.inf
            value = big if self.reduce == "min" else -big
        return jnp.full(self.shape, value, self.dtype)

    def update(self, total: jax.Array, value: jax.Array) -> jax.Array:
        value = value.astype(self.dtype)
        if self.reduce == "sum":
            return total + value
        if self.reduce == "min":
            return jnp.minimum(total, value)
        if self.reduce == "max":
            return jnp.maximum(total, value)
        return value


@runtime_checkable
class MultiAgentEnv(Protocol):
    """The contract above, checkable with isinstance (members only, not their shapes)."""

    num_agents: int
    obs_size: int
    action_size: int
    global_state_size: int
    reward_components: tuple[str, ...]
    episode_metrics: dict[str, EpisodeMetric]

    @property
    def default_params(self) -> Any: ...

    def reset(self, key: jax.Array, params: Any) -> tuple[jax.Array, Any]: ...

    def step(self, key: jax.Array, state: Any, action: jax.Array, params: Any
             ) -> tuple[jax.Array, Any, jax.Array, jax.Array, dict[str, Any]]: ...

    def observe(self, state: Any, params: Any) -> jax.Array: ...

    def global_state(self, state: Any, params: Any) -> jax.Array: ...

    def active(self, state: Any) -> jax.Array: ...

    def check_params(self, params: Any) -> list[str]: ...

    def observation_spec(self, params: Any) -> ArraySpec: ...

    def action_spec(self, params: Any) -> ArraySpec: ...

    def global_state_spec(self, params: Any) -> ArraySpec: ...
