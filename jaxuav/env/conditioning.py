"""Weight conditioning: an episode's reward weights ω drawn at its start and shown to the agents.

`WeightConditioned(env, distribution)` wraps any env of the contract whose params hold
`reward_weights` (R,) (UAVEnv: (α, β, γ) of eq. 10). Each reset draws ω from `distribution`
(or, with `distribution=None`, takes ω = params.reward_weights, so that evaluation passes ω as
data and never recompiles between weight vectors). ω is kept in the state for the whole
episode, the inner env is stepped with `reward_weights = ω`, so the reward (and every logged
return) is the ω-weighted one, and ω is appended to every agent's observation and to every
row of the global state, so that actor and critic both read it. Under the auto-reset wrapper
(which resets through this one), ω is re-drawn at every episode start.

Shapes: obs (N, O + R), global_state (N, C + R); info gains "reward_weights" (R,), the ω of the
episode that was stepped.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxuav.env.protocol import ArraySpec
from jaxuav.env.wrapper import Wrapper


@dataclass(frozen=True)
class WeightDistribution:
    """Where ω comes from at an episode start.

    kind "dirichlet": Dirichlet(concentration, ..., concentration) on the simplex
        (concentration 1: uniform on the simplex; larger: nearer its centre; smaller: nearer
        its corners and edges);
    kind "box": each ω_r uniform in [low_r, high_r] (not normalised).
    corners: with "dirichlet", the share of episodes whose ω is a corner of the simplex (one
        objective alone, each corner equally likely) instead of a Dirichlet draw. A Dirichlet
        never draws a corner exactly, and what a policy should do there can differ from what
        it does anywhere near it (with nothing but safety to weigh, not flying is best; any
        weight on time or coverage pays for flying), so the front's ends are trained only if
        they are drawn. 0 (the default) draws exactly as before.
    """

    kind: Literal["dirichlet", "box"] = "dirichlet"
    concentration: float = 1.0
    low: tuple = ()
    high: tuple = ()
    corners: float = 0.0

    def sample(self, key: jax.Array, size: int) -> jax.Array:
        """(size,) float32 weights."""
        if self.kind == "box":
            low, high = jnp.asarray(self.low, jnp.float32), jnp.asarray(self.high, jnp.float32)
            return jax.random.uniform(key, (size,), jnp.float32, low, high)
        if not self.corners:
            return jax.random.dirichlet(key, jnp.full((size,), self.concentration, jnp.float32))
        k_mix, k_corner, k_draw = jax.random.split(key, 3)
        drawn = jax.random.dirichlet(k_draw, jnp.full((size,), self.concentration, jnp.float32))
        corner = jax.nn.one_hot(jax.random.randint(k_corner, (), 0, size), size,
                                dtype=jnp.float32)
        return jnp.where(jax.random.bernoulli(k_mix, self.corners), corner, drawn)


@struct.dataclass
class ConditionedState:
    env_state: Any
    weights: jax.Array  # (R,) ω of this episode


class WeightConditioned(Wrapper):
    """`env` with per-episode reward weights ω in its state and its observations."""

    def __init__(self, env, distribution: WeightDistribution | None = None):
        if not hasattr(env.default_params, "reward_weights"):
            raise TypeError(f"WeightConditioned: {type(env).__name__}'s params have no "
                            f"reward_weights to condition on")
        self.env, self.distribution = env, distribution
        self.num_weights = len(env.reward_components)

    def __eq__(self, other):
        return (type(other) is type(self) and other.env == self.env
                and other.distribution == self.distribution)

    def __hash__(self):
        return hash((type(self), self.env, self.distribution))

    @property
    def obs_size(self) -> int:
        return self.env.obs_size + self.num_weights

    @property
    def global_state_size(self) -> int:
        return self.env.global_state_size + self.num_weights

    def observation_spec(self, params) -> ArraySpec:
        return ArraySpec((self.num_agents, self.obs_size))

    def global_state_spec(self, params) -> ArraySpec:
        return ArraySpec((self.num_agents, self.global_state_size))

    def reset(self, key: jax.Array, params) -> tuple[jax.Array, ConditionedState]:
        k_weights, k_env = jax.random.split(key)
        if self.distribution is None:
            weights = jnp.asarray(params.reward_weights, jnp.float32)
        else:
            weights = self.distribution.sample(k_weights, self.num_weights)
        obs, env_state = self.env.reset(k_env, params.replace(reward_weights=weights))
        return append_weights(obs, weights), ConditionedState(env_state, weights)

    def step(self, key: jax.Array, state: ConditionedState, action: jax.Array, params):
        inner = params.replace(reward_weights=state.weights)
        obs, env_state, reward, done, info = self.env.step(key, state.env_state, action, inner)
        info["reward_weights"] = state.weights
        return (append_weights(obs, state.weights), ConditionedState(env_state, state.weights),
                reward, done, info)

    def observe(self, state: ConditionedState, params) -> jax.Array:
        inner = params.replace(reward_weights=state.weights)
        return append_weights(self.env.observe(state.env_state, inner), state.weights)

    def global_state(self, state: ConditionedState, params) -> jax.Array:
        inner = params.replace(reward_weights=state.weights)
        return append_weights(self.env.global_state(state.env_state, inner), state.weights)

    def active(self, state: ConditionedState) -> jax.Array:
        return self.env.active(state.env_state)


def append_weights(x: jax.Array, weights: jax.Array) -> jax.Array:
    """(N, D) -> (N, D + R): ω (R,) appended to every row, as a conditioned actor and critic
    read their inputs (the one place this layout is written)."""
    return jnp.concatenate([x, jnp.broadcast_to(weights, (x.shape[0], weights.shape[-1]))],
                           axis=-1)


def check_weights(values, size: int, key: str = "--weights") -> tuple[np.ndarray, str | None]:
    """A user's weight vector as float32 (size,), scaled to sum to 1, and a notice when it had
    to be scaled (None otherwise). Raises ValueError naming `key` for a wrong length, a
    negative or non-finite entry, or all zeros. Accepts a sequence or text like "0.2,0.3,0.5"."""
    if isinstance(values, str):
        try:
            values = [float(x) for x in values.replace(" ", "").split(",") if x]
        except ValueError:
            raise ValueError(f"{key}: expected {size} comma-separated numbers, e.g. "
                             f"{','.join(['%.2g' % (1 / size)] * size)}, got {values!r}") from None
    w = np.asarray(values, np.float64).reshape(-1)
    if w.shape != (size,):
        raise ValueError(f"{key}: expected {size} weights (one per reward component), got "
                         f"{w.shape[0]}: {w.tolist()}")
    if not np.all(np.isfinite(w)) or np.any(w < 0) or not np.any(w > 0):
        raise ValueError(f"{key}: weights must be finite, >= 0 and not all zero, got "
                         f"{w.tolist()}")
    total = w.sum()
    notice = None
    if abs(total - 1.0) > 1e-6:
        w = w / total
        notice = (f"{key}: weights sum to {total:g}, not 1; using them scaled to "
                  f"{[round(x, 4) for x in w.tolist()]}")
    return w.astype(np.float32), notice
