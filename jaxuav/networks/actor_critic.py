"""Actor and critic (paper Fig. 4): FC -> LSTM/GRU (or FC) -> FC -> head, ReLU.

Both take sequences: inputs (T, B, D) with reset flags (T, B), and a hidden state per sequence.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxuav.networks.init import orthogonal
from jaxuav.networks.recurrent import Hidden, RecurrentCore, stack_frames

if TYPE_CHECKING:
    import distrax

_ACTIVATIONS = {"relu": nn.relu, "tanh": nn.tanh}


def dense(features: int, kernel_init, x: jax.Array) -> jax.Array:
    """nn.Dense over the last axis of x (..., D), applied to x flattened to (-1, D): XLA:CPU
    compiles the weight gradient of a (T, B, D) input, a product contracting two axes, at half
    the speed of the same product on (T B, D) (benchmarks/RESULTS.md). Same parameters and
    names as nn.Dense; call it inside a compact method."""
    y = nn.Dense(features, kernel_init=kernel_init)(x.reshape(-1, x.shape[-1]))
    return y.reshape(*x.shape[:-1], features)


class Torso(nn.Module):
    """FC(fc_size) -> recurrent(rnn_size), or FC(rnn_size) when cell is None -> FC(fc_size);
    with cell None and rnn_size 0, FC(fc_size) -> FC(fc_size) (no middle layer).
    cell "stack": no recurrent layer, the input is the last `frames` inputs (frame stacking,
    `stack_frames`), then as for None."""

    fc_size: int
    rnn_size: int
    cell: Literal["lstm", "gru", "stack"] | None
    activation: str = "relu"

    @nn.compact
    def __call__(self, hidden: Hidden, x: jax.Array, resets: jax.Array):
        act = _ACTIVATIONS[self.activation]
        if self.cell == "stack":
            x, hidden = stack_frames(hidden, x, resets)
        x = act(dense(self.fc_size, orthogonal(2 ** 0.5), x))
        if self.cell in (None, "stack"):
            if self.rnn_size:
                x = act(dense(self.rnn_size, orthogonal(2 ** 0.5), x))
        else:
            x, hidden = RecurrentCore(self.cell, self.rnn_size)(hidden, x, resets)
        x = act(dense(self.fc_size, orthogonal(2 ** 0.5), x))
        return x, hidden


class Actor(nn.Module):
    """Gaussian policy over the 3D acceleration command, shared by all UAVs.

    Returns a distrax MultivariateNormalDiag with mean (T, B, A) from the network and a learned,
    state-independent standard deviation (exp of a parameter vector), and the new hidden state.
    """

    action_size: int
    fc_size: int = 128
    rnn_size: int = 64
    cell: Literal["lstm", "gru", "stack"] | None = "lstm"
    activation: str = "relu"
    init_log_std: float = -0.5

    @nn.compact
    def __call__(self, hidden: Hidden, obs: jax.Array, resets: jax.Array):
        x, hidden = Torso(self.fc_size, self.rnn_size, self.cell, self.activation)(
            hidden, obs, resets)
        mean = dense(self.action_size, orthogonal(0.01), x)
        log_std = self.param("log_std", nn.initializers.constant(self.init_log_std),
                             (self.action_size,))
        return normal(mean, jnp.exp(log_std) * jnp.ones_like(mean)), hidden


def normal(mean: jax.Array, scale: jax.Array) -> "distrax.MultivariateNormalDiag":
    """The diagonal Gaussian of `mean` and `scale` (..., A). distrax is imported here, when a
    policy is traced, not with the package: it is a third of the package's import time (1.1 s
    of 3), and a process that reads its programs from the store never traces one."""
    import distrax

    return distrax.MultivariateNormalDiag(mean, scale)


class Critic(nn.Module):
    """State value from the critic's input (global state or own observation): V (T, B), or
    with num_values = R > 0 one value per reward component, (T, B, R) (the vector critic)."""

    fc_size: int = 128
    rnn_size: int = 64
    cell: Literal["lstm", "gru", "stack"] | None = "lstm"
    activation: str = "relu"
    num_values: int = 0

    @nn.compact
    def __call__(self, hidden: Hidden, x: jax.Array, resets: jax.Array):
        x, hidden = Torso(self.fc_size, self.rnn_size, self.cell, self.activation)(
            hidden, x, resets)
        value = dense(max(self.num_values, 1), orthogonal(1.0), x)
        return (value if self.num_values else value[..., 0]), hidden
