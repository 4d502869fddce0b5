"""The MAPPO agent: networks built from the network section, and the calls shared by rollout
and update.

Agents are an axis: observations are (T, E, N, obs_size). The actor runs on every UAV of every
env as a batch of E N sequences with shared parameters. The centralised critic (CTDE) reads the
global state once per env, because under the shared team reward its value is the same for all
UAVs: K = 1 critic sequence per env. The local critic (independent learning, IPPO) reads each
UAV's own observation: K = N.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxuav.config import NetworkConfig
from jaxuav.networks import Actor, ActorSpec, Critic, initial_hidden
from jaxuav.networks.actor_critic import Gate, normal, num_experts, one_hot_categorical
from jaxuav.networks.recurrent import hidden_width


class Agent(NamedTuple):
    actor: Actor
    critic: Critic
    actor_cell: str | None
    critic_cell: str | None
    actor_width: int  # of each hidden array (`hidden_width`)
    critic_width: int
    centralised: bool
    num_agents: int
    num_values: int = 0  # 0: scalar critic; R: one value per reward component

    @property
    def vector_critic(self) -> bool:
        return self.num_values > 0

    @property
    def critic_per_env(self) -> int:
        """K: critic sequences per env."""
        return 1 if self.centralised else self.num_agents

    def init_hidden(self, num_envs: int) -> tuple:
        """(actor hidden for E N sequences, critic hidden for E K sequences), all zeros."""
        return (initial_hidden(self.actor_cell, num_envs * self.num_agents, self.actor_width),
                initial_hidden(self.critic_cell, num_envs * self.critic_per_env,
                               self.critic_width))

    def critic_input(self, obs: jax.Array, global_state: jax.Array) -> jax.Array:
        """(..., E, K, C) critic input from obs (..., E, N, O) and global state (..., E, N, G)."""
        return global_state[..., :1, :] if self.centralised else obs

    def init_params(self, key: jax.Array, obs_size: int, critic_size: int) -> dict:
        k_a, k_c = jax.random.split(key)
        h_a, h_c = self.init_hidden(1)
        reset = jnp.zeros((1, 1), bool)
        return {
            "actor": self.actor.init(k_a, tuple(h[:1] for h in h_a), jnp.zeros((1, 1, obs_size)),
                                     reset),
            "critic": self.critic.init(k_c, tuple(h[:1] for h in h_c),
                                       jnp.zeros((1, 1, critic_size)), reset),
        }

    def policy(self, params: dict, hidden: tuple, obs: jax.Array, starts: jax.Array):
        """obs (T, E, N, O), starts (T, E) -> (distribution over (T, E, N, A), new hidden)."""
        t, e, n = obs.shape[:3]
        resets = jnp.repeat(starts, n, axis=1)
        dist, hidden = self.actor.apply(params["actor"], hidden, obs.reshape(t, e * n, -1),
                                        resets)
        return _reshape_dist(dist, (t, e, n)), hidden

    def value(self, params: dict, hidden: tuple, critic_obs: jax.Array, starts: jax.Array):
        """critic_obs (T, E, K, C), starts (T, E) -> (values (T, E, K), or (T, E, K, R) for
        the vector critic, new hidden)."""
        t, e, k = critic_obs.shape[:3]
        resets = jnp.repeat(starts, k, axis=1)
        v, hidden = self.critic.apply(params["critic"], hidden,
                                      critic_obs.reshape(t, e * k, -1), resets)
        return v.reshape(t, e, k, *v.shape[2:]), hidden


def _reshape_dist(dist: Any, lead: tuple) -> Any:
    if hasattr(dist, "logits"):  # the categorical head
        return one_hot_categorical(dist.logits.reshape(*lead, -1))
    return normal(dist.loc.reshape(*lead, -1), dist.scale_diag.reshape(*lead, -1))


def _cells(network: NetworkConfig) -> tuple[str | None, str | None]:
    """(actor cell, critic cell): the recurrent cell where network.rnn puts one, "stack"
    for both when frames > 1 (frame stacking, rnn = none), else None."""
    if network.frames > 1:
        return "stack", "stack"
    return (network.cell if network.rnn in ("both", "actor") else None,
            network.cell if network.rnn in ("both", "critic") else None)


def gate(network: NetworkConfig, components: tuple[str, ...]) -> Gate:
    """The experts' gate of `network` for an env of these reward components (expert_split
    names one of them; the config's checks refuse any other name)."""
    split = components.index(network.expert_split) if network.expert_split else -1
    regions = tuple((components.index(name), least) for name, least in network.regions())
    return Gate(network.expert_temperature, split, network.expert_split_at, regions)


def actor_spec(network: NetworkConfig, obs_size: int, action_size: int, num_weights: int = 0,
               head: str = "gaussian", components: tuple[str, ...] = ()) -> ActorSpec:
    """The actor of `network` for observations of obs_size (+ num_weights entries of ω), with
    the `head` of the env's actions (`action_head`) and the env's reward components."""
    g = gate(network, components)
    return ActorSpec(obs_size=obs_size, action_size=action_size, cell=_cells(network)[0],
                     fc_size=network.fc_size, rnn_size=network.rnn_size,
                     activation=network.activation, init_log_std=network.init_log_std,
                     num_weights=num_weights, frames=network.frames,
                     conditioning=network.conditioning, head=head,
                     expert_temperature=g.temperature, expert_split=g.split,
                     expert_split_at=g.split_at, expert_regions=g.regions)


def action_head(env, env_params) -> str:
    """"categorical" where the env's action spec is (one-hot discrete actions), else
    "gaussian"."""
    return "categorical" if env.action_spec(env_params).categorical else "gaussian"


def make_agent(network: NetworkConfig, num_agents: int, action_size: int, obs_size: int,
               critic_size: int, num_values: int = 0, num_weights: int = 0,
               head: str = "gaussian", components: tuple[str, ...] = ()) -> Agent:
    """The networks of `network` for an env with `num_agents` agents of `action_size` actions,
    actor inputs of obs_size and critic inputs of critic_size numbers; num_values: 0 for a
    scalar critic, else one value per reward component; num_weights: the entries of ω at the
    end of both inputs (weight-conditioned), else 0; head: the actor's distribution
    (`action_head`); components: the env's reward components (for the experts' gate)."""
    actor_cell, critic_cell = _cells(network)
    common = dict(fc_size=network.fc_size, rnn_size=network.rnn_size,
                  activation=network.activation, num_weights=num_weights,
                  conditioning=network.conditioning, gate=gate(network, components))
    experts = num_experts(network.conditioning, num_weights, common["gate"])
    return Agent(
        actor=Actor(action_size=action_size, cell=actor_cell,
                    init_log_std=network.init_log_std, head=head, **common),
        critic=Critic(cell=critic_cell, num_values=num_values, **common),
        actor_cell=actor_cell, critic_cell=critic_cell,
        actor_width=hidden_width(actor_cell, network.rnn_size, network.frames, obs_size,
                                 experts),
        critic_width=hidden_width(critic_cell, network.rnn_size, network.frames, critic_size,
                                  experts),
        centralised=network.critic == "centralised", num_agents=num_agents,
        num_values=num_values)
