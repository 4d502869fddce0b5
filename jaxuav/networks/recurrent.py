"""LSTM and GRU cores that run a whole sequence with episode resets in one call.

The input projection x W_x of every time step is one matmul before the time loop; only the
small recurrent matmul h W_h stays inside `lax.scan`. The rollout calls the same code with a
sequence of length 1, so acting and training compute identical functions.

Training differentiates the loop with a hand-written backward pass (`scan_cells`), which is
what makes long sequences fast on CPU. Autodiff of a scan adds the recurrent weight's gradient
h^T dz into an accumulator at every step (a small outer product and a read and write of the
whole (H, G H) gradient, per step); here the loop only carries the hidden state's gradient,
stacks each step's dz, and W_h's gradient is one matmul over all steps afterwards. The gates'
derivatives come from the saved activations, so the backward loop evaluates no sigmoid or tanh
(XLA:CPU emits scalar code for a fusion holding more than one of them). Measured on a 2-core
CPU (benchmarks/recurrent_core.py), a GRU(128)'s forward and backward over 128 steps x 12
sequences (whole-rollout training at JaxMARL's sizes) ran 2.2x faster than autodiff, the
default LSTM(64) at 10 steps x 320 sequences 1.4x; the gradients agree with autodiff's to
float rounding (tests/mappo/test_train.py).
"""

from __future__ import annotations

import functools
from typing import Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxuav.networks.init import orthogonal

Hidden = tuple  # (h, c) for an LSTM, (h,) for a GRU, (past inputs,) for frame stacking,
#   () for none; each (B, width)
Cell = Literal["lstm", "gru"]
GATES = {"lstm": 4, "gru": 3}


def hidden_width(cell: str | None, rnn_size: int, frames: int, input_size: int,
                 experts: int = 1) -> int:
    """Width of each hidden array: rnn_size for an LSTM or GRU, (frames - 1) * input_size for
    frame stacking ("stack": the inputs before the current one), 0 without memory; times
    `experts` for a mixture of experts (`actor_critic.num_experts`), each its own state."""
    if cell == "stack":
        return (frames - 1) * input_size * experts
    return rnn_size * experts if cell else 0


def initial_hidden(cell: str | None, batch: int, size: int) -> Hidden:
    """All-zero hidden state for `batch` sequences of width `size` (`hidden_width`); () when
    the network has no memory."""
    count = {"lstm": 2, "gru": 1, "stack": 1, None: 0}[cell]
    return tuple(jnp.zeros((batch, size)) for _ in range(count))


def stack_frames(hidden: Hidden, x: jax.Array, resets: jax.Array) -> tuple[jax.Array, Hidden]:
    """Frame stacking, the memory without a recurrent layer: x (T, B, D), resets (T, B),
    hidden ((B, (k - 1) D),) the k - 1 inputs before the first -> (windows (T, B, k D), the
    last k inputs at each step, oldest first, with zeros for steps before the episode's first,
    and the new hidden state). It has no parameters."""
    (past,) = hidden
    width = x.shape[-1]

    def body(past, inputs):
        xt, reset = inputs
        window = jnp.concatenate([jnp.where(reset[:, None], 0.0, past), xt], -1)
        return window[:, width:], window

    past, windows = jax.lax.scan(body, past, (x, resets))
    return windows, (past,)


class RecurrentCore(nn.Module):
    """x (T, B, D), resets (T, B) bool (True: step t starts a new episode), hidden (B, H)...
    -> (outputs (T, B, H), final hidden). The hidden state is zeroed before any step whose
    reset flag is set, so no information crosses an episode boundary."""

    cell: Cell
    size: int

    @nn.compact
    def __call__(self, hidden: Hidden, x: jax.Array, resets: jax.Array):
        gates = GATES[self.cell]
        w_x = self.param("w_x", nn.initializers.lecun_normal(), (x.shape[-1], gates * self.size))
        w_h = self.param("w_h", orthogonal(), (self.size, gates * self.size))
        b = self.param("b", nn.initializers.zeros, (gates * self.size,))
        # (T, B, gates * H), all steps at once, as one (T B, D) product (see `dense`)
        x_proj = (x.reshape(-1, x.shape[-1]) @ w_x + b).reshape(*x.shape[:-1], -1)
        if x.shape[0] == 1:  # acting: one step, no loop to pay for
            carry = tuple(jnp.where(resets[0, :, None], 0.0, c) for c in hidden)
            hidden, _ = _FORWARD[self.cell](carry, x_proj[0], w_h)
            return hidden[0][None], hidden
        return scan_cells(self.cell, w_h, x_proj, resets, hidden)


# ------------------------------------------------------------------------------ the cells
# forward(carry, x_proj, w_h) -> (new carry, saved): carry is the hidden state already zeroed
#     where an episode starts; saved[0] is that carry's h (W_h's gradient needs it), the rest
#     is what the backward step needs.
# backward(d_carry, saved) -> (d_carry through every path but h W_h, dz of h W_h, dz of x_proj)

def _lstm_forward(carry, x_proj, w_h):
    h, c = carry
    size = h.shape[-1]
    z = x_proj + h @ w_h
    i = jax.nn.sigmoid(z[..., :size])
    f = jax.nn.sigmoid(z[..., size:2 * size] + 1.0)  # forget bias 1
    g = jnp.tanh(z[..., 2 * size:3 * size])
    o = jax.nn.sigmoid(z[..., 3 * size:])
    c = f * c + i * g
    tanh_c = jnp.tanh(c)
    h_new = o * tanh_c
    return (h_new, c), (h, carry[1], i, f, g, o, tanh_c)


def _lstm_backward(d_carry, saved):
    dh, dc = d_carry
    _, c_prev, i, f, g, o, tanh_c = saved
    dc = dc + dh * o * (1.0 - tanh_c * tanh_c)
    dz = jnp.concatenate([dc * g * i * (1.0 - i), dc * c_prev * f * (1.0 - f),
                          dc * i * (1.0 - g * g), dh * tanh_c * o * (1.0 - o)], -1)
    return (jnp.zeros_like(dh), dc * f), dz, dz


def _gru_forward(carry, x_proj, w_h):
    (h,) = carry
    size = h.shape[-1]
    hz = h @ w_h
    r = jax.nn.sigmoid(x_proj[..., :size] + hz[..., :size])
    u = jax.nn.sigmoid(x_proj[..., size:2 * size] + hz[..., size:2 * size])
    hz_n = hz[..., 2 * size:]
    n = jnp.tanh(x_proj[..., 2 * size:] + r * hz_n)
    return ((1.0 - u) * n + u * h,), (h, r, u, n, hz_n)


def _gru_backward(d_carry, saved):
    (dh,) = d_carry
    h, r, u, n, hz_n = saved
    d_pre_n = dh * (1.0 - u) * (1.0 - n * n)  # through n = tanh(x_n + r hz_n)
    d_pre_r = d_pre_n * hz_n * r * (1.0 - r)
    d_pre_u = dh * (h - n) * u * (1.0 - u)
    d_hz = jnp.concatenate([d_pre_r, d_pre_u, d_pre_n * r], -1)
    d_x = jnp.concatenate([d_pre_r, d_pre_u, d_pre_n], -1)
    return (dh * u,), d_hz, d_x


_FORWARD = {"lstm": _lstm_forward, "gru": _gru_forward}
_BACKWARD = {"lstm": _lstm_backward, "gru": _gru_backward}


# ----------------------------------------------------------------------------- the loop
def _scan_forward(cell: Cell, w_h, x_proj, resets, hidden):
    """The sequence loop, differentiable by autodiff too (the tests' reference)."""
    forward = _FORWARD[cell]

    def body(carry, inputs):
        xp, reset = inputs
        carry = tuple(jnp.where(reset[:, None], 0.0, c) for c in carry)
        carry, saved = forward(carry, xp, w_h)
        return carry, (carry[0], saved)

    hidden, (outputs, saved) = jax.lax.scan(body, hidden, (x_proj, resets))
    return (outputs, hidden), saved


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def scan_cells(cell: Cell, w_h, x_proj, resets, hidden):
    """cell over a sequence: w_h (H, G H), x_proj (T, B, G H), resets (T, B) bool, hidden
    (B, H)... -> (outputs (T, B, H), final hidden). Its gradient is the hand-written backward
    pass described in the module docstring."""
    return _scan_forward(cell, w_h, x_proj, resets, hidden)[0]


def _scan_cells_fwd(cell, w_h, x_proj, resets, hidden):
    result, saved = _scan_forward(cell, w_h, x_proj, resets, hidden)
    return result, (w_h, resets, saved)


def _scan_cells_bwd(cell, residuals, cotangents):
    w_h, resets, saved = residuals
    d_outputs, d_hidden = cotangents
    backward, w_h_t = _BACKWARD[cell], w_h.T

    def body(d_carry, inputs):
        d_out, saved_t, reset = inputs
        d_carry = (d_carry[0] + d_out,) + d_carry[1:]
        d_prev, d_hz, d_x = backward(d_carry, saved_t)
        d_prev = (d_prev[0] + d_hz @ w_h_t,) + d_prev[1:]
        keep = ~reset[:, None]  # a reset cut the carry: nothing flows back through it
        return tuple(jnp.where(keep, d, 0.0) for d in d_prev), (d_hz, d_x)

    d_hidden0, (d_hz, d_x) = jax.lax.scan(body, d_hidden, (d_outputs, saved, resets),
                                          reverse=True)
    # One matmul over every step, on (T B, .) operands: XLA:CPU compiles the two-axis
    # contraction of the (T, B, .) ones at half the speed.
    d_w_h = saved[0].reshape(-1, saved[0].shape[-1]).T @ d_hz.reshape(-1, d_hz.shape[-1])
    return d_w_h, d_x, None, d_hidden0


scan_cells.defvjp(_scan_cells_fwd, _scan_cells_bwd)
