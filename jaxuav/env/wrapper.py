"""The base class of env wrappers: it forwards the contract's members, and only those.

A wrapper that changes a member overrides it; everything else of the contract reads through
to the wrapped env. Anything outside the contract (a UAV world's `obs_layout`, `num_uavs`, ...)
is not forwarded: reach it through `.unwrapped`, so that what a wrapper offers is explicit.
"""

from __future__ import annotations

from typing import Any


class Wrapper:
    """Wraps `env` (any env of `jaxuav.env.protocol`); subclasses override what they change."""

    def __init__(self, env):
        self.env = env

    @property
    def unwrapped(self):
        """The innermost env, under every wrapper."""
        return getattr(self.env, "unwrapped", self.env)

    # Sizes and names.
    @property
    def num_agents(self) -> int:
        return self.env.num_agents

    @property
    def obs_size(self) -> int:
        return self.env.obs_size

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def global_state_size(self) -> int:
        return self.env.global_state_size

    @property
    def reward_components(self) -> tuple[str, ...]:
        return self.env.reward_components

    @property
    def episode_metrics(self) -> dict:
        return self.env.episode_metrics

    @property
    def default_params(self) -> Any:
        return self.env.default_params

    # Functions of params.
    def check_params(self, params) -> list[str]:
        return self.env.check_params(params)

    def observation_spec(self, params):
        return self.env.observation_spec(params)

    def action_spec(self, params):
        return self.env.action_spec(params)

    def global_state_spec(self, params):
        return self.env.global_state_spec(params)

    # Functions of the state: a wrapper with a state of its own overrides each of them.
    def reset(self, key, params):
        return self.env.reset(key, params)

    def step(self, key, state, action, params):
        return self.env.step(key, state, action, params)

    def observe(self, state, params):
        return self.env.observe(state, params)

    def global_state(self, state, params):
        return self.env.global_state(state, params)

    def active(self, state):
        return self.env.active(state)

    def __eq__(self, other) -> bool:
        return type(other) is type(self) and other.env == self.env

    def __hash__(self) -> int:
        return hash((type(self), self.env))

    def __repr__(self) -> str:
        # Every attribute, so wrappers that differ show differently: compiled programs are
        # stored under their env's repr (jaxuav.program_store).
        fields = ", ".join(f"{name}={value!r}" for name, value in vars(self).items())
        return f"{type(self).__name__}({fields})"
