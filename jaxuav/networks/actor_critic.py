"""Actor and critic (paper Fig. 4): FC -> LSTM/GRU (or FC) -> FC -> head, ReLU.

Both take sequences: inputs (T, B, D) with reset flags (T, B), and a hidden state per sequence.

A weight-conditioned network can be a mixture of experts gated by ω (conditioning
"experts"): whole networks, each with its own parameters and recurrent state, whose outputs
are mixed by a fixed gate (not learnt), so that behaviours one shared network would have to
hold side by side (a survey, a straight flight home) are learnt by different parameters:
- one expert per objective, gate softmax(ω / expert_temperature): near a corner of the
  simplex that corner's expert flies alone, between the corners they blend;
- with expert_split = r >= 0, two experts split at ω_r = expert_split_at: the gate is
  (1 - s, s), s = sigmoid((ω_r - expert_split_at) / expert_temperature);
- with regions ((r_0, w_0), ..., (r_{K-2}, w_{K-2})), K experts: expert k flies the ω whose
  component r_k weighs at least w_k, the first region that holds, the last expert the rest;
  softly, expert k's share is s_k Π_{j<k} (1 - s_j), s_k = sigmoid((ω_{r_k} - w_k) /
  expert_temperature) (`jaxuav.policy.compose` makes such a mixture of policies trained
  apart).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxuav.networks.init import orthogonal
from jaxuav.networks.recurrent import Hidden, RecurrentCore, stack_frames

if TYPE_CHECKING:
    import distrax

_ACTIVATIONS = {"relu": nn.relu, "tanh": nn.tanh}
# How a weight-conditioned network reads ω (`Torso`; "experts": the module docstring).
Conditioning = Literal["input", "film", "experts"]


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
    conditioning: Conditioning = "input"  # "experts" reads ω as "input" does, per expert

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


def num_experts(conditioning: str, num_weights: int, gate: "Gate") -> int:
    """Networks in one actor or critic under conditioning "experts" (num_weights > 0): one
    per objective, 2 with a split, one per region and one more with regions; else 1. Each
    hidden array holds every expert's state side by side."""
    if conditioning != "experts" or num_weights == 0:
        return 1
    if gate.regions:
        return len(gate.regions) + 1
    return 2 if gate.split >= 0 else num_weights


@dataclass(frozen=True)
class Gate:
    """The experts' fixed gate (module docstring): regions, if any; else split < 0,
    softmax(ω / temperature); split = r >= 0, (1 - s, s) with s = sigmoid((ω_r - split_at) /
    temperature)."""

    temperature: float = 0.1
    split: int = -1
    split_at: float = 0.1
    regions: tuple[tuple[int, float], ...] = ()  # ((component, least weight), ...)

    def __call__(self, weights: jax.Array) -> jax.Array:
        """ω (..., W) -> the experts' shares (..., K), summing to 1."""
        if self.regions:
            rest, shares = jnp.ones(weights.shape[:-1], weights.dtype), []
            for r, least in self.regions:
                s = jax.nn.sigmoid((weights[..., r] - least) / self.temperature)
                shares.append(rest * s)
                rest = rest * (1.0 - s)
            return jnp.stack([*shares, rest], axis=-1)
        if self.split < 0:
            return jax.nn.softmax(weights / self.temperature, axis=-1)
        s = jax.nn.sigmoid((weights[..., self.split] - self.split_at) / self.temperature)
        return jnp.stack([1.0 - s, s], axis=-1)


def _mixture(fields: dict, gate: Gate, hidden: Hidden, x: jax.Array, resets: jax.Array):
    """K copies of _Expert(**fields) (K = num_experts), each with its own parameters (under
    "Experts"), run on the same inputs x (T, B, D + W), ω the last W = num_weights entries.
    hidden: each array (B, K H), expert k's state in columns [k H, (k + 1) H).
    -> (outputs (K, T, B, ...) as the module returns them, the gate's (T, B, K), hidden)."""
    count = num_experts("experts", fields["num_weights"], gate)
    stack = nn.vmap(_Expert, variable_axes={"params": 0}, split_rngs={"params": True},
                    in_axes=(0, None, None), out_axes=0, axis_size=count)
    split = tuple(h.reshape(h.shape[0], count, -1).swapaxes(0, 1) for h in hidden)
    outputs, split = stack(**fields, name="Experts")(split, x, resets)
    shares = gate(x[..., x.shape[-1] - fields["num_weights"]:])
    return outputs, shares, tuple(h.swapaxes(0, 1).reshape(h.shape[1], -1) for h in split)


def _mix(outputs: jax.Array, gate: jax.Array) -> jax.Array:
    """Σ_k gate_k outputs_k: outputs (K, T, B, D), gate (T, B, K) -> (T, B, D)."""
    return jnp.einsum("ktbd,tbk->tbd", outputs, gate)


def _actor_outputs(m, hidden: Hidden, obs: jax.Array, resets: jax.Array):
    """Inside m's compact method (an Actor, or one expert of it): ((the head's input: the
    Gaussian's mean or the logits (T, B, A), log_std (A,); zeros for a categorical head),
    new hidden)."""
    x, hidden = Torso(m.fc_size, m.rnn_size, m.cell, m.activation, m.num_weights,
                      m.conditioning)(hidden, obs, resets)
    out = dense(m.action_size, orthogonal(0.01), x)  # near 0 (uniform logits) at first
    if m.head == "categorical":
        return (out, jnp.zeros(m.action_size)), hidden
    log_std = m.param("log_std", nn.initializers.constant(m.init_log_std), (m.action_size,))
    return (out, log_std), hidden


def _critic_outputs(m, hidden: Hidden, x: jax.Array, resets: jax.Array):
    """Inside m's compact method (a Critic, or one expert of it): (values (T, B, max(R, 1)),
    new hidden)."""
    x, hidden = Torso(m.fc_size, m.rnn_size, m.cell, m.activation, m.num_weights,
                      m.conditioning)(hidden, x, resets)
    return dense(max(m.num_values, 1), orthogonal(1.0), x), hidden


class Actor(nn.Module):
    """The policy shared by all agents, and its new hidden state.

    head "gaussian" (continuous actions, e.g. the UAV's 3D acceleration command): a distrax
    MultivariateNormalDiag with mean (T, B, A) from the network and a learned,
    state-independent standard deviation (exp of the parameter vector log_std).
    head "categorical" (an env whose action spec is categorical): a distrax
    OneHotCategorical over A choices with logits (T, B, A) from the network, whose samples
    and mode are one-hot float32 (T, B, A).
    conditioning "experts": the mean (or logits) and log_std are the gate's mixture of the
    experts' (module docstring).
    """

    action_size: int
    fc_size: int = 128
    rnn_size: int = 64
    cell: Literal["lstm", "gru", "stack"] | None = "lstm"
    activation: str = "relu"
    init_log_std: float = -0.5
    num_weights: int = 0  # ω's entries at the end of obs (conditioned policies)
    conditioning: Conditioning = "input"  # how ω is read (`Torso`, the module docstring)
    head: Literal["gaussian", "categorical"] = "gaussian"
    gate: Gate = Gate()  # the experts' (conditioning "experts")

    @nn.compact
    def __call__(self, hidden: Hidden, obs: jax.Array, resets: jax.Array):
        if num_experts(self.conditioning, self.num_weights, self.gate) > 1:
            (outs, log_stds), gate, hidden = _mixture(
                dict(fc_size=self.fc_size, rnn_size=self.rnn_size, cell=self.cell,
                     activation=self.activation, num_weights=self.num_weights, head=self.head,
                     action_size=self.action_size, init_log_std=self.init_log_std),
                self.gate, hidden, obs, resets)
            out, log_std = _mix(outs, gate), gate @ log_stds
        else:
            (out, log_std), hidden = _actor_outputs(self, hidden, obs, resets)
        if self.head == "categorical":
            return one_hot_categorical(out), hidden
        return normal(out, jnp.exp(log_std) * jnp.ones_like(out)), hidden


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
    with num_values = R > 0 one value per reward component, (T, B, R) (the vector critic).
    conditioning "experts": the gate's mixture of the experts' values."""

    fc_size: int = 128
    rnn_size: int = 64
    cell: Literal["lstm", "gru", "stack"] | None = "lstm"
    activation: str = "relu"
    num_values: int = 0
    num_weights: int = 0  # as for the actor
    conditioning: Conditioning = "input"
    gate: Gate = Gate()

    @nn.compact
    def __call__(self, hidden: Hidden, x: jax.Array, resets: jax.Array):
        if num_experts(self.conditioning, self.num_weights, self.gate) > 1:
            values, gate, hidden = _mixture(
                dict(fc_size=self.fc_size, rnn_size=self.rnn_size, cell=self.cell,
                     activation=self.activation, num_weights=self.num_weights,
                     num_values=self.num_values),
                self.gate, hidden, x, resets)
            value = _mix(values, gate)
        else:
            value, hidden = _critic_outputs(self, hidden, x, resets)
        return (value if self.num_values else value[..., 0]), hidden


class _Expert(nn.Module):
    """One expert of an Actor (head set) or a Critic (head None): that network's layers with
    ω read as input (`_actor_outputs`, `_critic_outputs`)."""

    fc_size: int
    rnn_size: int
    cell: Literal["lstm", "gru", "stack"] | None
    activation: str
    num_weights: int
    head: str | None = None
    action_size: int = 0
    init_log_std: float = 0.0
    num_values: int = 0
    conditioning: str = "input"

    @nn.compact
    def __call__(self, hidden: Hidden, x: jax.Array, resets: jax.Array):
        outputs = _critic_outputs if self.head is None else _actor_outputs
        return outputs(self, hidden, x, resets)
