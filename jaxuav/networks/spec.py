"""The actor's architecture as one hashable value: what `Policy` rebuilds the actor from,
saved with checkpoints and policy files."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from jaxuav.networks.actor_critic import Actor, Gate, num_experts
from jaxuav.networks.recurrent import hidden_width, initial_hidden


@dataclass(frozen=True)
class ActorSpec:
    """Everything the actor's function depends on. The actor reads (..., obs_size +
    num_weights): the env's observation, then ω where the policy is weight-conditioned
    (num_weights = the env's reward components; 0 for fixed weights)."""

    obs_size: int
    action_size: int
    cell: str | None = "lstm"  # "lstm", "gru", "stack" (frame stacking), or None: feed-forward
    fc_size: int = 128
    rnn_size: int = 64
    activation: str = "relu"
    init_log_std: float = -0.5
    num_weights: int = 0
    frames: int = 1  # inputs the "stack" cell reads (the current one and frames - 1 before)
    conditioning: str = "input"  # how a conditioned actor reads ω: "input", "film" (`Torso`)
    #   or "experts" (one network per objective, gated by ω: `jaxuav.networks.actor_critic`)
    head: str = "gaussian"  # "gaussian" (continuous actions) or "categorical" (one-hot)
    expert_temperature: float = 0.1  # the experts' gate (`actor_critic.Gate`)
    expert_split: int = -1  # -1: an expert per objective; r: two, split at ω_r = expert_split_at
    expert_split_at: float = 0.1
    expert_regions: tuple[tuple[int, float], ...] = ()  # ((component, least weight), ...):
    #   expert k flies the ω where the first region that holds is k's, the last the rest

    def build(self) -> Actor:
        return Actor(action_size=self.action_size, fc_size=self.fc_size,
                     rnn_size=self.rnn_size, cell=self.cell, activation=self.activation,
                     init_log_std=self.init_log_std, num_weights=self.num_weights,
                     conditioning=self.conditioning, head=self.head,
                     gate=self.gate)

    @property
    def gate(self) -> Gate:
        return Gate(self.expert_temperature, self.expert_split, self.expert_split_at,
                    self.expert_regions)

    def initial_hidden(self, rows: int) -> tuple:
        """The hidden state at an episode start, one row per agent."""
        return initial_hidden(self.cell, rows, hidden_width(
            self.cell, self.rnn_size, self.frames, self.obs_size + self.num_weights,
            num_experts(self.conditioning, self.num_weights, self.gate)))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "ActorSpec":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"actor spec: unknown fields {unknown}")
        if "expert_regions" in values:  # JSON gives lists; the spec is hashable
            values = {**values, "expert_regions": tuple(
                (int(r), float(w)) for r, w in values["expert_regions"])}
        return cls(**values)
