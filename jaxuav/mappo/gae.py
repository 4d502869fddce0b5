"""Generalised advantage estimation with separate termination and episode-end flags."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def compute_gae(rewards: jax.Array, values: jax.Array, next_values: jax.Array,
                terminated: jax.Array, episode_end: jax.Array, gamma: float, lam: float
                ) -> tuple[jax.Array, jax.Array]:
    """Advantages and value targets, (T, ...) each, scanning backward over time.

    rewards, values, next_values, terminated, episode_end: (T, ...), the same trailing shape.
    next_values[t] is V of the observation after step t: the next observation of the same
    episode, or, where the episode was truncated at t, the value of its final observation.
    terminated[t]: step t ended the episode in a terminal state, so nothing is bootstrapped.
    episode_end[t]: step t ended the episode (terminated or truncated), so the advantage does
    not flow back from step t+1, which belongs to the next episode.

        delta_t = r_t + gamma (1 - terminated_t) next_values_t - values_t
        A_t     = delta_t + gamma lam (1 - episode_end_t) A_{t+1}
        R_t     = A_t + values_t
    """
    not_term = 1.0 - terminated.astype(values.dtype)
    not_end = 1.0 - episode_end.astype(values.dtype)
    deltas = rewards + gamma * not_term * next_values - values

    def body(adv_next, inputs):
        delta, cont = inputs
        adv = delta + gamma * lam * cont * adv_next
        return adv, adv

    _, advantages = jax.lax.scan(body, jnp.zeros_like(values[0]), (deltas, not_end),
                                 reverse=True)
    return advantages, advantages + values
