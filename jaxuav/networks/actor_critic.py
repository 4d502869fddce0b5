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


def dense(features: int, kernel_init, x: jax.Array, name: str | None = None) -> jax.Array:
    """nn.Dense over the last axis of x (..., D), applied to x flattened to (-1, D): XLA:CPU
    compiles the weight gradient of a (T, B, D) input, a product contracting two axes, at half
    the speed of the same product on (T B, D) (benchmarks/RESULTS.md). Same parameters and
    names as nn.Dense; call it inside a compact method."""
    y = nn.Dense(features, kernel_init=kernel_init, name=name)(x.reshape(-1, x.shape[-1]))
    return y.reshape(*x.shape[:-1], features)


class Torso(nn.Module):
    """FC(fc_size) -> recurrent(rnn_size), or FC(rnn_size) when cell is None -> FC(fc_size);
    with cell None and rnn_size 0, FC(fc_size) -> FC(fc_size) (no middle layer).
    cell "stack": no recurrent layer, the input is the last `frames` inputs (frame stacking,
    `stack_frames`), then as for None.

    conditioning "film" (with num_weights = W > 0: the input's last W entries are ω): ω is
    read as an input as before, and it also scales and shifts each FC layer's features before
    the activation, h (1 + s(ω)) + b(ω) (FiLM, Perez et al. 2018; a low-rank hypernetwork, as
    Pareto set learning uses to let one network represent different behaviours at different
    ω). s and b are linear in ω and start at zero, and they have their own names (FiLM_i),
    so at initialisation the torso is the "input" one, parameter for parameter."""

    fc_size: int
    rnn_size: int
    cell: Literal["lstm", "gru", "stack"] | None
    activation: str = "relu"
    num_weights: int = 0
    conditioning: Literal["input", "film"] = "input"

    @nn.compact
    def __call__(self, hidden: Hidden, x: jax.Array, resets: jax.Array):
        act = _ACTIVATIONS[self.activation]
        weights = x[..., x.shape[-1] - self.num_weights:]  # (T, B, W), ω where conditioned
        film = self.conditioning == "film" and self.num_weights > 0

        layers = []

        def fc(features: int, h: jax.Array) -> jax.Array:
            h = dense(features, orthogonal(2 ** 0.5), h)
            if film:
                scale, shift = jnp.split(dense(2 * features, nn.initializers.zeros, weights,
                                               f"FiLM_{len(layers)}"), 2, axis=-1)
                h = h * (1.0 + scale) + shift
            layers.append(features)
            return act(h)

        if self.cell == "stack":
            x, hidden = stack_frames(hidden, x, resets)
        x = fc(self.fc_size, x)
        if self.cell in (None, "stack"):
            if self.rnn_size:
                x = fc(self.rnn_size, x)
        else:
            x, hidden = RecurrentCore(self.cell, self.rnn_size)(hidden, x, resets)
        x = fc(self.fc_size, x)
        return x, hidden


class Actor(nn.Module):
    """The policy shared by all agents, and its new hidden state.

    head "gaussian" (continuous actions, e.g. the UAV's 3D acceleration command): a distrax
    MultivariateNormalDiag with mean (T, B, A) from the network and a learned,
    state-independent standard deviation (exp of the parameter vector log_std).
    head "categorical" (an env whose action spec is categorical): a distrax
    OneHotCategorical over A choices with logits (T, B, A) from the network, whose samples
    and mode are one-hot float32 (T, B, A).
    """

    action_size: int
    fc_size: int = 128
    rnn_size: int = 64
    cell: Literal["lstm", "gru", "stack"] | None = "lstm"
    activation: str = "relu"
    init_log_std: float = -0.5
    num_weights: int = 0  # ω's entries at the end of obs (conditioned policies), for FiLM
    conditioning: Literal["input", "film"] = "input"  # how ω is read (`Torso`)
    head: Literal["gaussian", "categorical"] = "gaussian"

    @nn.compact
    def __call__(self, hidden: Hidden, obs: jax.Array, resets: jax.Array):
        x, hidden = Torso(self.fc_size, self.rnn_size, self.cell, self.activation,
                          self.num_weights, self.conditioning)(hidden, obs, resets)
        mean = dense(self.action_size, orthogonal(0.01), x)
        if self.head == "categorical":  # near-uniform at first, as the Gaussian near 0
            return one_hot_categorical(mean), hidden
        log_std = self.param("log_std", nn.initializers.constant(self.init_log_std),
                             (self.action_size,))
        return normal(mean, jnp.exp(log_std) * jnp.ones_like(mean)), hidden


def normal(mean: jax.Array, scale: jax.Array) -> "distrax.MultivariateNormalDiag":
    """The diagonal Gaussian of `mean` and `scale` (..., A). distrax is imported here, when a
    policy is traced, not with the package: it is a third of the package's import time (1.1 s
    of 3), and a process that reads its programs from the store never traces one."""
    import distrax

    return distrax.MultivariateNormalDiag(mean, scale)


def one_hot_categorical(logits: jax.Array) -> "distrax.OneHotCategorical":
    """The categorical distribution of `logits` (..., A) over one-hot float32 actions (as
    `normal`, distrax is imported when traced)."""
    import distrax

    return distrax.OneHotCategorical(logits=logits, dtype=jnp.float32)


class Critic(nn.Module):
    """State value from the critic's input (global state or own observation): V (T, B), or
    with num_values = R > 0 one value per reward component, (T, B, R) (the vector critic)."""

    fc_size: int = 128
    rnn_size: int = 64
    cell: Literal["lstm", "gru", "stack"] | None = "lstm"
    activation: str = "relu"
    num_values: int = 0
    num_weights: int = 0  # as for the actor
    conditioning: Literal["input", "film"] = "input"

    @nn.compact
    def __call__(self, hidden: Hidden, x: jax.Array, resets: jax.Array):
        x, hidden = Torso(self.fc_size, self.rnn_size, self.cell, self.activation,
                          self.num_weights, self.conditioning)(hidden, x, resets)
        value = dense(max(self.num_values, 1), orthogonal(1.0), x)
        return (value if self.num_values else value[..., 0]), hidden
