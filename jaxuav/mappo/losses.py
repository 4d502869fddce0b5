"""The clipped PPO objectives of the paper: eq. 5/9 (actor) and eq. 6 (critic)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def masked_mean(x: jax.Array, mask: jax.Array) -> jax.Array:
    mask = mask.astype(x.dtype)
    return jnp.sum(x * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def actor_loss(log_prob: jax.Array, old_log_prob: jax.Array, advantages: jax.Array,
               entropy: jax.Array, mask: jax.Array, clip_eps: float, ent_coef: float
               ) -> tuple[jax.Array, dict]:
    """Negative of eq. 5: -(1/Bn) sum [min(r A, clip(r, 1-tau, 1+tau) A) + sigma S].

    All inputs share one shape (e.g. (T, B)); mask selects the samples that count (UAVs still
    flying). Returns the loss to minimise and diagnostics (ratio statistics, KL, clip fraction).
    """
    log_ratio = log_prob - old_log_prob
    ratio = jnp.exp(log_ratio)
    surrogate = jnp.minimum(ratio * advantages,
                            jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * advantages)
    objective = masked_mean(surrogate, mask)
    mean_entropy = masked_mean(entropy, mask)
    loss = -(objective + ent_coef * mean_entropy)
    stats = {
        "policy_objective": objective,
        "entropy": mean_entropy,
        "approx_kl": masked_mean((ratio - 1.0) - log_ratio, mask),
        "clip_fraction": masked_mean((jnp.abs(ratio - 1.0) > clip_eps).astype(ratio.dtype),
                                     mask),
        "ratio_max_deviation": jnp.max(jnp.where(mask, jnp.abs(ratio - 1.0), 0.0)),
    }
    return loss, stats


def critic_loss(values: jax.Array, old_values: jax.Array, targets: jax.Array,
                clip_eps: float) -> jax.Array:
    """Eq. 6: mean of max[(V - R)^2, (clip(V, V_old - eps, V_old + eps) - R)^2]."""
    clipped = old_values + jnp.clip(values - old_values, -clip_eps, clip_eps)
    return jnp.mean(jnp.maximum((values - targets) ** 2, (clipped - targets) ** 2))
