"""PettingZoo `ParallelEnv` view of any env of the jaxuav contract (`jaxuav.env.protocol`):
NumPy in, NumPy out, one compiled reset and step."""

from __future__ import annotations

from typing import Any, ClassVar

import jax
import numpy as np

try:
    from gymnasium import spaces
    from pettingzoo import ParallelEnv
except ImportError as err:
    raise ImportError("jaxuav.adapters.pettingzoo needs the optional extra: "
                      "pip install 'jaxuav[pettingzoo]'") from err

from jaxuav.env import AutoResetWrapper, MultiAgentEnv

from jaxuav.envs.uav import UAVEnv


class UAVParallelEnv(ParallelEnv):
    """An env's episode behind the PettingZoo parallel API; build it with `to_pettingzoo`.

    Agents "uav_0" .. "uav_{N-1}" (for a UAVEnv; "agent_i" for other envs) are the env's agents
    in order. Per agent:
      observation: (obs_size,) float32, the agent's row of the env's observation, bounded as
          the env's observation_spec says (for UAVEnv -inf / inf: several blocks scale with
          ratios of params, e.g. obstacle height minus altitude / ceiling exceeds 1 when
          obstacles are taller than the ceiling, as by default);
      action: (action_size,) float32 within the env's action_spec (for UAVEnv: [-1, 1],
          acceleration command per axis times max_accel, m/s^2); where the action spec is
          categorical, an int in [0, action_size), a `Discrete` space (the env gets it
          one-hot);
      reward: the team reward of the step (a Python float, the same for every agent);
      info: "reward_components" (R,) float32, the unweighted components of the step (named by
          env.reward_components); "arrived", "crashed" (bool) the agent's status after the
          step. Empty after reset.

    Episode ends: a UAV that arrives or crashes gets termination True; its observation, reward
    and info of that step are returned once, then it leaves `agents`. When the episode reaches
    params.max_steps, every agent still flying gets truncation True (an agent that finishes on
    that very step is terminated, not truncated) and `agents` empties. A new episode needs
    reset().

    Randomness: one jax PRNG key, `jax.random.key(seed)` at construction and on reset(seed=s).
    Each reset and each step splits it, `key, sub = jax.random.split(key)`, and hands `sub` to
    the env, so a run can be replayed on the raw env with the same keys.

    reset and step are jitted once with params as an argument: assigning new `params` (same
    tree structure) never recompiles. Rendering is not supported (render_mode is None).
    """

    metadata: ClassVar[dict[str, Any]] = {"name": "jaxuav_uav_v0", "render_modes": []}

    def __init__(self, env: MultiAgentEnv, params: Any, seed: int):
        self.env = env
        self.params = params
        self.render_mode = None
        prefix = "uav" if isinstance(env, UAVEnv) else "agent"
        self.possible_agents = [f"{prefix}_{i}" for i in range(env.num_agents)]
        self.agents: list[str] = []
        self._index = {agent: i for i, agent in enumerate(self.possible_agents)}
        obs_spec, action_spec = env.observation_spec(params), env.action_spec(params)
        # One space object per agent, created once: PettingZoo requires the same object on every
        # call, and separate objects keep each agent's sampling RNG independent.
        self.observation_spaces = {
            agent: spaces.Box(obs_spec.low, obs_spec.high, (env.obs_size,), np.float32)
            for agent in self.possible_agents}
        self._categorical = action_spec.categorical
        self.action_spaces = {
            agent: (spaces.Discrete(env.action_size) if self._categorical else
                    spaces.Box(action_spec.low, action_spec.high, (env.action_size,),
                               np.float32))
            for agent in self.possible_agents}
        self._reset = jax.jit(env.reset)
        self._step = jax.jit(env.step)
        self._key = jax.random.key(seed)
        self._state = None

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """Start an episode; seed re-seeds the key stream (None continues it). options: unused."""
        if seed is not None:
            self._key = jax.random.key(seed)
        self._key, key = jax.random.split(self._key)
        obs, self._state = self._reset(key, self.params)
        obs = np.array(obs)  # a writable host copy, (N, obs_size)
        self.agents = self.possible_agents[:]
        return ({agent: obs[i] for i, agent in enumerate(self.agents)},
                {agent: {} for agent in self.agents})

    def step(self, actions: dict[str, np.ndarray]):
        """Advance every live agent by one step (dt s).

        actions: agent -> (3,) array, required for every agent in `agents`; actions of agents
        that already finished are ignored, as the env ignores UAVs no longer flying.
        Returns (observations, rewards, terminations, truncations, infos), each keyed by the
        agents that were live before this step.
        """
        if not self.agents:
            raise RuntimeError("step() called with no live agents: call reset() first")
        unknown = sorted(set(actions) - set(self.possible_agents))
        if unknown:
            raise ValueError(f"actions for unknown agents {unknown}; agents are "
                             f"{self.possible_agents}")
        missing = [agent for agent in self.agents if agent not in actions]
        if missing:
            raise ValueError(f"no action for live agents {missing}: every agent in "
                             f"env.agents needs one")
        # Finished UAVs keep a zero row: the env ignores their actions, and a fixed (N, 3)
        # shape keeps the one compiled step.
        action = np.zeros((self.env.num_agents, self.env.action_size), np.float32)
        for agent in self.agents:
            if self._categorical:
                action[self._index[agent]] = self._one_hot(agent, actions[agent])
                continue
            a = np.asarray(actions[agent], np.float32)
            if a.shape != (self.env.action_size,):
                raise ValueError(f"action of {agent} must have shape "
                                 f"({self.env.action_size},), got {a.shape}")
            action[self._index[agent]] = a

        self._key, key = jax.random.split(self._key)
        obs, self._state, reward, _, info = self._step(key, self._state, action, self.params)
        # One device-to-host transfer for everything returned.
        obs, reward, arrived, crashed, truncated, parts = jax.device_get(
            (obs, reward, info["arrived"], info["crashed"], info["truncated"],
             info["reward_components"]))
        obs = np.array(obs)  # writable, unlike the transferred buffer

        observations, rewards, terminations, truncations, infos = {}, {}, {}, {}, {}
        for agent in self.agents:
            i = self._index[agent]
            observations[agent] = obs[i]
            rewards[agent] = float(reward[i])
            terminations[agent] = bool(arrived[i] or crashed[i])
            truncations[agent] = bool(truncated) and not terminations[agent]
            infos[agent] = {"reward_components": np.array(parts[i]),
                            "arrived": bool(arrived[i]), "crashed": bool(crashed[i])}
        self.agents = [agent for agent in self.agents
                       if not (terminations[agent] or truncations[agent])]
        return observations, rewards, terminations, truncations, infos

    def _one_hot(self, agent: str, choice) -> np.ndarray:
        """A discrete action (an int in [0, action_size)) as the env's one-hot row."""
        n = self.env.action_size
        if np.ndim(choice) != 0 or not np.issubdtype(np.asarray(choice).dtype, np.integer) \
                or not 0 <= int(choice) < n:
            raise ValueError(f"action of {agent} must be an int in [0, {n}), got {choice!r}")
        return np.eye(n, dtype=np.float32)[int(choice)]


def to_pettingzoo(env: MultiAgentEnv, params: Any = None, seed: int = 0) -> "UAVParallelEnv":
    """A PettingZoo `ParallelEnv` running `env` under `params` (default: env.default_params).

    env must be a raw env of the contract (not auto-reset: PettingZoo episodes end and are
    reset by the caller). seed starts the jax key stream; see `UAVParallelEnv`.
    """
    if isinstance(env, AutoResetWrapper) or not isinstance(env, MultiAgentEnv):
        raise TypeError(f"to_pettingzoo needs a raw env of the jaxuav contract (not "
                        f"auto-reset), got {type(env).__name__}")
    return UAVParallelEnv(env, env.default_params if params is None else params, seed)
