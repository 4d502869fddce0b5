"""A trained policy outside the trainer: one object to load, act with and roll out.

    policy = Policy.load("runs/my-run")                # latest readable checkpoint, seed 0
    hidden = policy.init_hidden(num_uavs)
    action, hidden = policy.act(obs, hidden, starts)    # obs (N, O), starts (N,) bool
    stats = policy.rollout(env, params, key, episodes=100)

A policy trained with `weights="conditioned"` takes the reward weights ω (α, β, γ) it should
fly for as an argument, as data: `policy.act(obs, hidden, starts, weights=[0.2, 0.3, 0.5])`,
`policy.rollout_fn(weights=...)`; changing ω never recompiles.

With the run's `shield` not "off" (the default is "eval"), `act`, `rollout` and `episode`
pass the actions through the safety filter that fits the run's env (`EnvSpec.shield`), where
one does; `shielded=False` flies the bare policy. `rollout_fn` is always the bare policy (fly
it in `policy.shielded_env(env)` for the filter).

`act` runs one jitted function of plain arrays: it needs nothing from the trainer at run time,
so it can drive an autopilot loop from plain Python. Every evaluation path (`evaluate`, the
notebook, the latency benchmark) flies policies through this object.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial

from jaxuav import registry
from jaxuav.config import Config, ConfigError
from jaxuav.env.conditioning import append_weights, check_weights
from jaxuav.evaluation import rollout_episode, rollout_stats
from jaxuav.networks import ActorSpec
from jaxuav.policy import files
from jaxuav.program_store import named


class Policy:
    """The actor of one trained seed: its spec and parameters, the config it was trained with
    (its env, reward weights and safety filter), and where it came from. Load one with
    `Policy.load(run_dir)` or `Policy.from_file(path)` (`jaxuav.policy.files`)."""

    def __init__(self, config: Config, spec: ActorSpec, params: dict, step: int | None = None,
                 run_dir: Path | None = None, seed_index: int = 0):
        self.config, self.spec, self.params = config, spec, params
        self.step, self.run_dir, self.seed_index = step, run_dir, seed_index
        self._env_and_params = None  # the run's env and params, made on first use

    @property
    def action_size(self) -> int:
        return self.spec.action_size

    @property
    def num_rewards(self) -> int:
        """Reward components of the run's env (the size of ω)."""
        return len(self.env.reward_components)

    @property
    def env(self):
        """The env this policy was trained on (the run's `env.id` with its keys)."""
        return self._made()[0]

    def _made(self) -> tuple:
        """(env, params) of the run, made once."""
        if self._env_and_params is None:
            self._env_and_params = registry.make_from(self.config.env)
        return self._env_and_params

    @functools.cached_property
    def shield(self):
        """The safety filter that fits the run's env (`EnvSpec.shield`), or None."""
        return registry.shield_of(self.config.env.id)

    @property
    def conditioned(self) -> bool:
        """Trained for any reward weights (weights="conditioned"): ω is an input."""
        return self.config.weights == "conditioned"

    def weights(self, values=None) -> jax.Array:
        """The ω this policy flies for, (R,) float32. Conditioned: `values` checked and
        scaled to sum to 1 (with a printed notice when scaled); None gives the run's
        env.reward_weights scaled to sum to 1. Fixed: the trained env.reward_weights, and any
        other ω is refused."""
        trained = self._trained_weights
        if values is None or trained is None:
            return self._default_weights
        if isinstance(values, jax.Array) and self.conditioned:
            return values  # already checked (e.g. from a weight grid): keep it traced
        w, notice = check_weights(values, self.num_rewards)
        if not self.conditioned:
            if not np.allclose(w, trained / trained.sum()):
                raise ValueError(f"--weights: this policy was trained for the fixed weights "
                                 f"{trained.tolist()} (weights=\"fixed\"); flying it for "
                                 f"other weights needs a run trained with "
                                 f"weights=conditioned")
            return jnp.asarray(trained)
        if notice:
            print(f"notice: {notice}")
        return jnp.asarray(w)

    @functools.cached_property
    def _trained_weights(self) -> np.ndarray | None:
        """The run's env.reward_weights (R,), None for an env whose reward is not weighted;
        read once, since building the env's params costs more than a decision (a
        conditioned `act` without weights paid it on every call)."""
        params = self.config.env_params()
        if not hasattr(params, "reward_weights"):
            return None
        return np.asarray(params.reward_weights, np.float32)

    @functools.cached_property
    def _default_weights(self) -> jax.Array:
        """`weights()` without values."""
        trained = self._trained_weights
        if trained is None:
            return jnp.ones(self.num_rewards, jnp.float32)
        return jnp.asarray(trained / trained.sum() if self.conditioned else trained)

    @classmethod
    def load(cls, run_dir: str | Path, seed_index: int = 0, step: int | None = None
             ) -> "Policy":
        """Seed `seed_index` of a run, from checkpoint `step` (default: the latest readable
        one, with a warning for each damaged one above it)."""
        return files.load_policy(cls, run_dir, step, seed_index)

    @classmethod
    def open(cls, path: str | Path, seed_index: int = 0, step: int | None = None
             ) -> "Policy":
        """A run's policy (seed `seed_index`, checkpoint `step`: see `load`), or a saved
        policy file's (the file, or a folder holding one, e.g. an experiment's cell)."""
        path = Path(path)
        file = files.policy_file(path)
        if file is None:
            return cls.load(path, seed_index, step)
        if seed_index or step is not None:
            raise ConfigError([f"--seed-index, --checkpoint: {file} holds one saved policy; "
                               f"leave them out"])
        return cls.from_file(file)

    @classmethod
    def from_state(cls, config: Config, algorithm, state, step: int,
                   run_dir: Path | None = None, seed_index: int = 0) -> "Policy":
        """Seed `seed_index` of a training state in memory (e.g. `host.session.train`'s):
        the policy `load` would read from its checkpoint (config: the run's, seed included;
        algorithm: the one that trained it)."""
        return files.policy_of_state(cls, config, algorithm, state, step, run_dir, seed_index)

    @classmethod
    def from_file(cls, path: str | Path) -> "Policy":
        """The policy `save` wrote to `path`."""
        return files.read_policy(cls, path)

    def save(self, path: str | Path) -> None:
        """Write this policy (its config, actor spec and parameters) to one file, so it can be
        flown without its run directory: `Policy.from_file(path)`."""
        files.write_policy(self, path)

    def init_hidden(self, num_agents: int) -> tuple:
        """The actor's hidden state at an episode start, one row per agent."""
        return self.spec.initial_hidden(num_agents)

    def act(self, obs: jax.Array, hidden: tuple, starts: jax.Array, key: jax.Array | None = None,
            deterministic: bool = True, weights=None, shielded: bool | None = None
            ) -> tuple[jax.Array, tuple]:
        """obs (N, O) as the env gives it, starts (N,) bool (their hidden state is reset
        first) -> (action (N, A) in [-1, 1], new hidden). deterministic: the Gaussian's mean
        (a categorical actor's: its most likely choice, one-hot); else pass a key. weights:
        the ω (R,) to fly for (see `weights`). shielded: pass the action through the env's
        safety filter (default: where one fits the env, unless the run's shield is "off")."""
        if not deterministic and key is None:
            raise ValueError("Policy.act: deterministic=False samples, so it needs a key")
        if obs.shape[-1] != self.spec.obs_size:
            raise ValueError(f"Policy.act: this policy reads observations of "
                             f"{self.spec.obs_size} numbers ({self.config.env.id}), got "
                             f"{obs.shape[-1]}")
        fn = _step_function(self.spec, deterministic)
        action, hidden = fn(self.params, self._input_weights(weights),
                            key if key is not None else jax.random.key(0), obs, hidden, starts)
        if self._shield_on(shielded):
            action = self.filter(obs, action)
        return action, hidden

    def filter(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """The env's safety filter with the run's shield_* settings: obs (N, O), action (N, A)
        -> the safe action (N, A)."""
        if self.shield is None:
            raise ValueError(f"Policy.filter: no safety filter fits {self.config.env.id}")
        env, params = self._made()
        settings = self.shield.settings(self.config.safety.settings())
        return _filter_function(self.shield, env)(params, settings, obs, action)

    def rollout_fn(self, deterministic: bool = True, weights=None) -> Partial:
        """policy_fn(key, obs, hidden, done) -> (action, hidden) for `rollout_stats`; the
        parameters and ω are traced, so new values of either do not recompile."""
        return Partial(_step_function(self.spec, deterministic), self.params,
                       self._input_weights(weights))

    def rollout(self, env, params, key: jax.Array, episodes: int, deterministic: bool = True,
                weights=None, shielded: bool | None = None) -> dict:
        """Per-episode statistics of `episodes` episodes (see `rollout_stats`); the env's
        reward is weighted by the same ω the policy flies for, and the actions pass through
        the safety filter when shielded (default: unless the run's shield is "off")."""
        w = self.weights(weights)
        return rollout_stats(self._flown(env, shielded), self.rollout_fn(deterministic, w), key,
                             episodes, self.env_params_for(params, w),
                             init_carry=self.init_hidden(env.num_agents))

    def episode(self, env, params, key: jax.Array, deterministic: bool = True, weights=None,
                shielded: bool | None = None):
        """One recorded episode (traj, final state) for pictures (see `rollout_episode`)."""
        w = self.weights(weights)
        return rollout_episode(self._flown(env, shielded), self.rollout_fn(deterministic, w),
                               key, self.env_params_for(params, w),
                               init_carry=self.init_hidden(env.num_agents))

    def shielded_env(self, env):
        """env with the run's safety filter in front of its actions (`EnvSpec.shield`)."""
        if self.shield is None:
            raise ValueError(f"Policy: no safety filter fits {self.config.env.id}; fly it "
                             f"bare (shielded=False)")
        return self.shield.wrap(env, self.shield.settings(self.config.safety.settings()))

    def _shield_on(self, shielded: bool | None) -> bool:
        """Filter or not: as asked, else as the run's shield says, where a filter fits the
        env (a policy of an env without one flies bare)."""
        if shielded is None:
            return self.config.shield != "off" and self.shield is not None
        return shielded

    def _flown(self, env, shielded: bool | None):
        return self.shielded_env(env) if self._shield_on(shielded) else env

    def env_params_for(self, params, weights: jax.Array):
        """params with the reward weighted by the ω a conditioned policy flies for (a fixed
        policy's params are left as given)."""
        return params.replace(reward_weights=weights) if self.conditioned else params

    def _input_weights(self, weights) -> jax.Array:
        """What the actor reads besides obs: ω for a conditioned policy, (0,) otherwise."""
        if not self.conditioned:
            if weights is not None:
                self.weights(weights)  # refuses an ω other than the trained one
            return _NO_WEIGHTS
        return self.weights(weights)


_NO_WEIGHTS = np.zeros((0,), np.float32)  # what a fixed-weight actor reads besides obs


@functools.lru_cache(maxsize=32)
def _step_function(spec: ActorSpec, deterministic: bool) -> Callable:
    """One decision of the actor `spec` describes, jitted: one per spec, shared by every
    policy of that architecture."""
    actor = spec.build()

    @jax.jit
    def step(params, weights, key, obs, hidden, starts):
        if spec.num_weights:  # the conditioned actor reads ω after the observation
            obs = append_weights(obs, weights)
        dist, hidden = actor.apply(params, hidden, obs[None], starts[None])
        action = dist.mode() if deterministic else dist.sample(seed=key)
        return jnp.clip(action[0], -1.0, 1.0), hidden

    return named(step, f"actor_step({spec!r}, deterministic={deterministic})")


@functools.lru_cache(maxsize=32)
def _filter_function(shield: Any, env: Any) -> Callable:
    """The env's filter, jitted once per (filter, env)."""
    return jax.jit(functools.partial(shield.apply, env))
