"""Flax actor and critic with an optional LSTM/GRU core."""

from jaxuav.networks.actor_critic import Actor, Critic
from jaxuav.networks.recurrent import RecurrentCore, initial_hidden
from jaxuav.networks.spec import ActorSpec

__all__ = ["Actor", "ActorSpec", "Critic", "RecurrentCore", "initial_hidden"]
