"""Adapters between the jaxuav env contract (`jaxuav.env.protocol`) and JaxMARL.

`to_jaxmarl(env, params)`: a `jaxmarl.environments.MultiAgentEnv` running a jaxuav env, so
JaxMARL's wrappers and training loops drive it. `from_jaxmarl(env)`: an env of the jaxuav
contract running a JaxMARL env with continuous (Box) or discrete (Discrete) actions, so
jaxuav's trainer and evaluation drive it.
Both stay pure JAX: everything jits, vmaps and scans.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

try:
    from jaxmarl.environments import MultiAgentEnv as JaxMARLEnv
    from jaxmarl.environments import State as JaxMARLState
    from jaxmarl.environments.spaces import Box, Discrete
except ImportError as err:
    raise ImportError("jaxuav.adapters.jaxmarl needs the optional extra: "
                      "pip install 'jaxuav[jaxmarl]'") from err

from jaxuav.env import AutoResetWrapper, MultiAgentEnv

from jaxuav.envs.uav import UAVEnv
from jaxuav.env.protocol import ArraySpec


@struct.dataclass
class UAVJaxMARLState(JaxMARLState):
    """JaxMARL's base state (done: () bool, episode over; step: () int32, steps taken) around
    the jaxuav env's state."""

    env_state: Any


class UAVJaxMARLEnv(JaxMARLEnv):
    """A jaxuav env's episodes behind JaxMARL's `MultiAgentEnv` API; build it with `to_jaxmarl`.

    Agents "uav_0" .. "uav_{N-1}" (for a UAVEnv; "agent_i" for other envs) are the env's agents
    in order; params are fixed at construction, as JaxMARL envs hold theirs. Per agent:
      observation: (obs_size,) float32, the agent's row of the env's observation, a `Box`
          bounded as the env's observation_spec says;
      action: (action_size,) float32, a `Box` as the env's action_spec says (for UAVEnv
          [-1, 1], acceleration command per axis times max_accel, m/s^2); where the action
          spec is categorical, an int, a `Discrete(action_size)` (the env gets it one-hot);
      reward: () float32, the env's reward of the agent (the team reward, for UAVEnv);
      done: () bool, the agent no longer plays (arrived or crashed) or the episode ended;
          dones["__all__"]: the episode ended (terminated or truncated).
    info of step_env, every entry (N,) per agent so that JaxMARL's training loops can reshape
    it to (num_envs * num_agents,): "terminated", "truncated" (the episode's, broadcast);
    "arrived", "crashed" (status after the step); "reward_<name>" for each of the env's
    reward_components (unweighted).

    JaxMARL's own `step` splits its key into (step key, reset key), runs `step_env` and
    replaces the state by `reset(reset key)` where the episode ended; jaxuav's AutoResetWrapper
    splits its key the same way, so both produce the same episodes from the same keys.
    """

    def __init__(self, env: MultiAgentEnv, params: Any):
        super().__init__(env.num_agents)
        self.env = env
        self.params = params
        prefix = "uav" if isinstance(env, UAVEnv) else "agent"
        self.agents = [f"{prefix}_{i}" for i in range(env.num_agents)]
        obs_spec, action_spec = env.observation_spec(params), env.action_spec(params)
        self.observation_spaces = {
            agent: Box(obs_spec.low, obs_spec.high, (env.obs_size,), jnp.float32)
            for agent in self.agents}
        self.categorical = action_spec.categorical
        self.action_spaces = {
            agent: (Discrete(env.action_size) if self.categorical else
                    Box(action_spec.low, action_spec.high, (env.action_size,), jnp.float32))
            for agent in self.agents}

    def _split(self, x: jax.Array) -> dict[str, jax.Array]:
        """(N, ...) -> {agent: (...)}."""
        return {agent: x[i] for i, agent in enumerate(self.agents)}

    @partial(jax.jit, static_argnums=0)
    def reset(self, key: jax.Array) -> tuple[dict[str, jax.Array], UAVJaxMARLState]:
        obs, env_state = self.env.reset(key, self.params)
        state = UAVJaxMARLState(done=jnp.zeros((), bool), step=jnp.zeros((), jnp.int32),
                                env_state=env_state)
        return self._split(obs), state

    @partial(jax.jit, static_argnums=0)
    def step_env(self, key: jax.Array, state: UAVJaxMARLState, actions: dict[str, jax.Array]):
        """One step (params.dt s for UAVEnv) without reset: (obs, state, rewards, dones, info),
        dicts keyed by agent (see the class docstring)."""
        action = jnp.stack([jax.nn.one_hot(actions[agent], self.env.action_size)
                            if self.categorical else actions[agent]
                            for agent in self.agents])  # (N, A)
        obs, env_state, reward, done, info = self.env.step(key, state.env_state, action,
                                                           self.params)
        ended = info["terminated"] | info["truncated"]
        n = self.num_agents
        dones = {**self._split(done | ended), "__all__": ended}
        out_info = {"terminated": jnp.broadcast_to(info["terminated"], (n,)),
                    "truncated": jnp.broadcast_to(info["truncated"], (n,)),
                    "arrived": info["arrived"], "crashed": info["crashed"],
                    **{f"reward_{name}": info["reward_components"][:, r]
                       for r, name in enumerate(self.env.reward_components)}}
        state = UAVJaxMARLState(done=ended, step=state.step + 1, env_state=env_state)
        return self._split(obs), state, self._split(reward), dones, out_info

    def get_obs(self, state: UAVJaxMARLState) -> dict[str, jax.Array]:
        return self._split(self.env.observe(state.env_state, self.params))


def to_jaxmarl(env: MultiAgentEnv, params: Any = None) -> UAVJaxMARLEnv:
    """A JaxMARL `MultiAgentEnv` running `env` under `params` (default: env.default_params).

    env must be a raw env of the contract (not auto-reset: JaxMARL's `step` resets it).
    """
    if isinstance(env, AutoResetWrapper) or not isinstance(env, MultiAgentEnv):
        raise TypeError(f"to_jaxmarl needs a raw env of the jaxuav contract (not auto-reset), "
                        f"got {type(env).__name__}")
    params = env.default_params if params is None else params
    problems = env.check_params(params)
    if problems:
        raise ValueError("to_jaxmarl: invalid params: " + "; ".join(problems))
    return UAVJaxMARLEnv(env, params)


@struct.dataclass
class JaxMARLContractState:
    """The JaxMARL env's state, with the agents' goal status that the contract reports in
    info["arrived"] / info["crashed"] and through `active`."""

    env_state: Any
    arrived: jax.Array  # (N,) bool, always False: JaxMARL envs report no goal status
    crashed: jax.Array  # (N,) bool, always False, likewise


TIME_LIMITS = ("truncate", "terminate")


class JaxMARLContractEnv:
    """A JaxMARL env on the jaxuav contract; build it with `from_jaxmarl`.

    Agents are the JaxMARL env's `agents`, in order (N of them). Shapes:
      observation (N, obs_size): each agent's observation flattened and zero-padded to the
          largest agent's size, obs_size;
      action (N, action_size), where every agent's action space is a Box: in [-1, 1], agent
          i's first A_i entries (A_i its Box's size, action_size the largest) map affinely
          onto its Box [low, high] (-1 -> low, 1 -> high); the rest are ignored.
          Out-of-range entries are clipped;
      action (N, action_size), where every agent's is Discrete (the action spec is then
          categorical): agent i takes the argmax of its first n_i entries (n_i its number of
          choices, action_size the largest), so a one-hot row is that choice;
      reward (N,): the team reward, the mean of the agents' rewards, for every agent;
          reward_components ("reward",) holds the same team reward;
      global state (N, N obs_size + N): all padded observations concatenated, then the
          agent's one-hot id.
    done_i: the JaxMARL env's dones[agent_i] or the episode ended (dones["__all__"]). An ended
    episode is truncated when the JaxMARL env has `max_steps` and its state a `step` counter
    that has reached it (MPE, SMAX, Overcooked), else terminated. time_limit "terminate"
    reports the step limit as a termination instead: the task is then the fixed-horizon
    return, with no value after the limit, as JaxMARL's own baselines train it (their GAE
    treats every done as terminal); "truncate" (the default) bootstraps from the final
    observation, since the limit is not in the observation (Pardo et al. 2018). Agents never arrive or crash
    and stay active until the episode ends; there are no episode metrics. Params are the
    JaxMARL env's own (fixed on the object): `default_params` is the empty pytree ().

    step calls the JaxMARL env's `step_env`, never its auto-resetting `step`, so that jaxuav's
    AutoResetWrapper decides when to reset (with the env's `reset`).
    """

    reward_components = ("reward",)

    def __init__(self, env: JaxMARLEnv, made: tuple | None = None,
                 time_limit: str = "truncate"):
        if time_limit not in TIME_LIMITS:
            raise ValueError(f"time_limit: {time_limit!r} is not one of {', '.join(TIME_LIMITS)}")
        self.env = env
        self.time_limit = time_limit
        # (name, sorted kwargs, time_limit) when made by `make_jaxmarl`: equal if equal
        self.made = made if made is None else (*made, time_limit)
        self.agents = list(env.agents)
        self.num_agents = len(self.agents)
        obs_spaces = [env.observation_space(agent) for agent in self.agents]
        action_spaces = [env.action_space(agent) for agent in self.agents]
        for agent, space in zip(self.agents, obs_spaces):
            if not isinstance(space, Box):
                raise TypeError(f"from_jaxmarl needs Box observation spaces; {agent} has a "
                                f"{type(space).__name__}")
        kinds = {type(space) for space in action_spaces}
        if not (kinds <= {Box} or kinds <= {Discrete}):
            raise TypeError(f"from_jaxmarl needs every agent's action space to be a Box, or "
                            f"every one Discrete; got {sorted(k.__name__ for k in kinds)}")
        self.discrete = kinds <= {Discrete}
        obs_sizes = [math.prod(space.shape) for space in obs_spaces]
        self.obs_size = max(obs_sizes)
        self._choices = [int(space.n) for space in action_spaces] if self.discrete else []
        self.action_size = (max(self._choices) if self.discrete
                            else max(math.prod(space.shape) for space in action_spaces))
        self.global_state_size = self.num_agents * (self.obs_size + 1)
        self.episode_metrics = {}
        # Static (numpy) per-agent bounds: the affine map from [-1, 1] is built at trace time.
        self._action_low, self._action_high = [], []
        for agent, space in zip(self.agents, action_spaces if not self.discrete else []):
            low = np.broadcast_to(np.asarray(space.low, np.float32), space.shape).ravel()
            high = np.broadcast_to(np.asarray(space.high, np.float32), space.shape).ravel()
            if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
                raise ValueError(f"from_jaxmarl needs finite action bounds; {agent} has "
                                 f"[{low}, {high}]")
            self._action_low.append(low)
            self._action_high.append(high)
        # Padding adds zeros, so the bounds of a padded observation include 0.
        padded = any(size < self.obs_size for size in obs_sizes)
        self._obs_low = min([float(np.min(s.low)) for s in obs_spaces] + [0.0] * padded)
        self._obs_high = max([float(np.max(s.high)) for s in obs_spaces] + [0.0] * padded)
        self._max_steps = getattr(env, "max_steps", None)

    def __eq__(self, other):  # the same made env, or the same wrapped env object
        return type(other) is type(self) and (
            (other.env is self.env and other.time_limit == self.time_limit)
            or (self.made is not None and other.made == self.made))

    def __hash__(self):
        return hash((type(self).__name__, self.made or (id(self.env), self.time_limit)))

    @property
    def default_params(self) -> tuple:
        return ()

    def check_params(self, params) -> list[str]:
        return []

    def observation_spec(self, params) -> ArraySpec:
        return ArraySpec((self.num_agents, self.obs_size), low=self._obs_low,
                         high=self._obs_high)

    def action_spec(self, params) -> ArraySpec:
        if self.discrete:
            return ArraySpec((self.num_agents, self.action_size), low=0.0, high=1.0,
                             categorical=True)
        return ArraySpec((self.num_agents, self.action_size), low=-1.0, high=1.0)

    def global_state_spec(self, params) -> ArraySpec:
        return ArraySpec((self.num_agents, self.global_state_size),
                         low=min(self._obs_low, 0.0), high=max(self._obs_high, 1.0))

    def _stack(self, obs: dict[str, jax.Array]) -> jax.Array:
        """{agent: observation} -> (N, obs_size) float32, flattened and zero-padded."""
        rows = [jnp.ravel(obs[agent]).astype(jnp.float32) for agent in self.agents]
        return jnp.stack([jnp.pad(row, (0, self.obs_size - row.shape[0])) for row in rows])

    def reset(self, key: jax.Array, params) -> tuple[jax.Array, JaxMARLContractState]:
        obs, env_state = self.env.reset(key)
        none = jnp.zeros(self.num_agents, bool)
        return self._stack(obs), JaxMARLContractState(env_state=env_state, arrived=none,
                                                       crashed=none)

    def observe(self, state: JaxMARLContractState, params) -> jax.Array:
        return self._stack(self.env.get_obs(state.env_state))

    def global_state(self, state: JaxMARLContractState, params) -> jax.Array:
        joint = jnp.broadcast_to(self.observe(state, params).reshape(1, -1),
                                 (self.num_agents, self.num_agents * self.obs_size))
        return jnp.concatenate([joint, jnp.eye(self.num_agents)], -1)

    def active(self, state: JaxMARLContractState) -> jax.Array:
        return ~(state.arrived | state.crashed)

    def step(self, key: jax.Array, state: JaxMARLContractState, action: jax.Array, params):
        """One step of the JaxMARL env, without its auto-reset: (obs (N, obs_size), state,
        reward (N,), done (N,), info) as the contract says (see the class docstring)."""
        actions = self._actions(action)
        obs, env_state, rewards, dones, _ = self.env.step_env(key, state.env_state, actions)
        ended = jnp.asarray(dones["__all__"], bool)
        at_limit = (self.time_limit == "truncate" and self._max_steps is not None
                    and hasattr(env_state, "step")
                    and env_state.step >= self._max_steps)
        truncated = ended & at_limit
        team = jnp.mean(jnp.stack([rewards[agent] for agent in self.agents]).astype(jnp.float32))
        n = self.num_agents
        done = jnp.stack([jnp.asarray(dones[agent], bool) for agent in self.agents]) | ended
        info = {"terminated": ended & ~truncated, "truncated": truncated,
                "reward_components": jnp.full((n, 1), team), "arrived": state.arrived,
                "crashed": state.crashed, "metrics": {}}
        new = state.replace(env_state=env_state)
        return self._stack(obs), new, jnp.full((n,), team), done, info

    def _actions(self, action: jax.Array) -> dict[str, jax.Array]:
        """The contract's action (N, action_size) -> the JaxMARL env's {agent: action}."""
        if self.discrete:
            return {agent: jnp.argmax(action[i, :n]).astype(jnp.int32)
                    for i, (agent, n) in enumerate(zip(self.agents, self._choices))}
        a = jnp.clip(jnp.nan_to_num(action), -1.0, 1.0)
        return {agent: (low + (a[i, :low.size] + 1.0) * 0.5 * (high - low)).reshape(
                    self.env.action_space(agent).shape)
                for i, (agent, low, high) in enumerate(
                    zip(self.agents, self._action_low, self._action_high))}


def from_jaxmarl(env: JaxMARLEnv, time_limit: str = "truncate") -> JaxMARLContractEnv:
    """An env of the jaxuav contract running the JaxMARL env `env` (Box observation spaces;
    Box action spaces with finite bounds, or Discrete ones), e.g.
    jaxmarl.make("MPE_simple_spread_v3") (discrete moves) or with action_type="Continuous";
    time_limit: how its step limit ends an episode, "truncate" or "terminate"
    (`JaxMARLContractEnv`). Train it with make_train(config, env, env.default_params)."""
    if not isinstance(env, JaxMARLEnv):
        raise TypeError(f"from_jaxmarl needs a jaxmarl MultiAgentEnv, got {type(env).__name__}")
    return JaxMARLContractEnv(env, time_limit=time_limit)


def make_jaxmarl(name: str, time_limit: str = "truncate", **kwargs) -> JaxMARLContractEnv:
    """`from_jaxmarl(jaxmarl.make(name, **kwargs), time_limit)`, equal to any other env made
    with the same name, kwargs and time_limit (so compiled programs keyed on the env are
    shared); a clear error names the extra to install when JaxMARL is missing."""
    try:
        import jaxmarl
    except ImportError as err:
        raise ImportError(f"{name} needs JaxMARL: pip install 'jaxuav[jaxmarl]'") from err
    return JaxMARLContractEnv(jaxmarl.make(name, **kwargs), (name, tuple(sorted(kwargs.items()))),
                              time_limit)
