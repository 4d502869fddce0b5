"""LSTM and GRU cores that run a whole sequence with episode resets in one call.

The input projection x W_x of every time step is one matmul before the time loop; only the
small recurrent matmul h W_h stays inside `lax.scan`. The rollout calls the same code with a
sequence of length 1, so acting and training compute identical functions.
"""

from __future__ import annotations

from typing import Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxuav.networks.init import orthogonal

Hidden = tuple  # (h, c) for an LSTM, (h,) for a GRU, () for no recurrence; each (B, H)


def initial_hidden(cell: Literal["lstm", "gru"] | None, batch: int, size: int) -> Hidden:
    """All-zero hidden state for `batch` sequences; () when there is no recurrent layer."""
    count = {"lstm": 2, "gru": 1, None: 0}[cell]
    return tuple(jnp.zeros((batch, size)) for _ in range(count))


class RecurrentCore(nn.Module):
    """x (T, B, D), resets (T, B) bool (True: step t starts a new episode), hidden (B, H)...
    -> (outputs (T, B, H), final hidden). The hidden state is zeroed before any step whose
    reset flag is set, so no information crosses an episode boundary."""

    cell: Literal["lstm", "gru"]
    size: int

    @nn.compact
    def __call__(self, hidden: Hidden, x: jax.Array, resets: jax.Array):
        gates = 4 if self.cell == "lstm" else 3
        w_x = self.param("w_x", nn.initializers.lecun_normal(), (x.shape[-1], gates * self.size))
        w_h = self.param("w_h", orthogonal(), (self.size, gates * self.size))
        b = self.param("b", nn.initializers.zeros, (gates * self.size,))
        x_proj = x @ w_x + b  # (T, B, gates * H), all steps at once
        step = _lstm_step if self.cell == "lstm" else _gru_step

        def body(carry, inputs):
            xp, reset = inputs
            carry = tuple(jnp.where(reset[:, None], 0.0, c) for c in carry)
            carry = step(carry, xp, w_h, self.size)
            return carry, carry[0]

        if x.shape[0] == 1:  # acting: one step, no loop to pay for
            hidden, out = body(hidden, (x_proj[0], resets[0]))
            return out[None], hidden
        hidden, outputs = jax.lax.scan(body, hidden, (x_proj, resets))
        return outputs, hidden


def _lstm_step(carry, x_proj, w_h, size):
    h, c = carry
    z = x_proj + h @ w_h
    i, f, g, o = (z[..., k * size:(k + 1) * size] for k in range(4))
    c = jax.nn.sigmoid(f + 1.0) * c + jax.nn.sigmoid(i) * jnp.tanh(g)  # forget bias 1
    h = jax.nn.sigmoid(o) * jnp.tanh(c)
    return h, c


def _gru_step(carry, x_proj, w_h, size):
    (h,) = carry
    hz = h @ w_h
    r = jax.nn.sigmoid(x_proj[..., :size] + hz[..., :size])
    u = jax.nn.sigmoid(x_proj[..., size:2 * size] + hz[..., size:2 * size])
    n = jnp.tanh(x_proj[..., 2 * size:] + r * hz[..., 2 * size:])
    return ((1.0 - u) * n + u * h,)
