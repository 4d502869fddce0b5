"""A trained policy outside the trainer: one object to load, act with and roll out.

    policy = Policy.load("runs/my-run")                # latest readable checkpoint, seed 0
    hidden = policy.init_hidden(num_uavs)
    action, hidden = policy.act(obs, hidden, starts)    # obs (N, O), starts (N,) bool
    stats = policy.rollout(env, params, key, episodes=100)

A policy trained with `weights="conditioned"` takes the reward weights ω (α, β, γ) it should
fly for as an argument, as data: `policy.act(obs, hidden, starts, weights=[0.2, 0.3, 0.5])`,
`policy.rollout_fn(weights=...)`; changing ω never recompiles.

With the run's `shield` not "off" (the default is "eval"), `act`, `rollout` and `episode`
pass the actions of a UAVEnv policy through the safety filter (`jaxuav.safety`);
`shielded=False` flies the bare policy. `rollout_fn` is always the bare policy (fly it in
`Shielded(env)` for the filter).

`act` runs one jitted function of plain arrays: it needs nothing from the trainer at run time,
so it can drive an autopilot loop from plain Python. Every evaluation path (`evaluate`, the
notebook, the latency benchmark) flies policies through this object.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization
from jax.tree_util import Partial

from jaxuav import checkpoint, rundir
from jaxuav.config import Config, from_dict
from jaxuav.env import UAVEnv
from jaxuav.env.conditioning import check_weights
from jaxuav.evaluation import rollout_episode, rollout_stats
from jaxuav.mappo.agent import make_agent
from jaxuav.networks import initial_hidden
from jaxuav.registry import make_env


POLICY_FORMAT = "jaxuav-policy-1"  # of the file Policy.save writes


class PolicyLoadError(RuntimeError):
    """The run directory or its checkpoint cannot give a policy; the message says why."""


class Policy:
    """The actor of one trained seed: its config, parameters and where they came from."""

    def __init__(self, config: Config, params: dict, action_size: int, step: int | None = None,
                 run_dir: Path | None = None, seed_index: int = 0, num_rewards: int = 3):
        self.config, self.params, self.action_size = config, params, action_size
        self.step, self.run_dir, self.seed_index = step, run_dir, seed_index
        self.num_rewards = num_rewards
        self._filter_args = None  # (env params, shield params, obs layout), made on first use
        self._arch = _Architecture.of(config, action_size, num_rewards)

    @property
    def conditioned(self) -> bool:
        """Trained for any reward weights (weights="conditioned"): ω is an input."""
        return self.config.weights == "conditioned"

    def weights(self, values=None) -> jax.Array:
        """The ω this policy flies for, (R,) float32. Conditioned: `values` checked and
        scaled to sum to 1 (with a printed notice when scaled); None gives the run's
        env.reward_weights scaled to sum to 1. Fixed: the trained env.reward_weights, and any
        other ω is refused."""
        trained = np.asarray(self.config.env_params().reward_weights, np.float32)
        if values is None:
            return jnp.asarray(trained / trained.sum() if self.conditioned else trained)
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

    @classmethod
    def load(cls, run_dir: str | Path, seed_index: int = 0, step: int | None = None
             ) -> "Policy":
        """Seed `seed_index` of a run, from checkpoint `step` (default: the latest readable
        one, with a warning for each damaged one above it)."""
        config, params, step = load_policy(run_dir, step, seed_index)
        env = make_env(config)
        return cls(config, params, env.action_size, step, Path(run_dir), seed_index,
                   len(env.reward_components))

    def save(self, path: str | Path) -> None:
        """Write this policy (its config and actor parameters) to one file, so it can be
        flown without its run directory: `Policy.from_file(path)`."""
        blob = {"format": POLICY_FORMAT, "config": json.dumps(self.config.to_dict()),
                "step": -1 if self.step is None else int(self.step),
                "params": serialization.to_state_dict(jax.device_get(self.params))}
        rundir.write_atomic(Path(path), serialization.msgpack_serialize(blob))

    @classmethod
    def from_file(cls, path: str | Path) -> "Policy":
        """The policy `save` wrote to `path`."""
        path = Path(path)
        try:
            blob = serialization.msgpack_restore(path.read_bytes())
            if blob.get("format") != POLICY_FORMAT:
                raise ValueError(f"format {blob.get('format')!r}, expected {POLICY_FORMAT!r}")
            config = from_dict(json.loads(blob["config"]))
        except FileNotFoundError:
            raise PolicyLoadError(f"{path} does not exist") from None
        except Exception as err:  # msgpack, JSON or config errors: the file is damaged
            raise PolicyLoadError(f"{path} is not a saved jaxuav policy ({err})") from err
        env = make_env(config)
        step = int(blob["step"])
        return cls(config, jax.tree.map(jnp.asarray, blob["params"]), env.action_size,
                   None if step < 0 else step, num_rewards=len(env.reward_components))

    def init_hidden(self, num_agents: int) -> tuple:
        """The actor's hidden state at an episode start, one row per agent."""
        return initial_hidden(self._arch.cell, num_agents, self.config.rnn_size)

    def act(self, obs: jax.Array, hidden: tuple, starts: jax.Array, key: jax.Array | None = None,
            deterministic: bool = True, weights=None, shielded: bool | None = None
            ) -> tuple[jax.Array, tuple]:
        """obs (N, O) as the env gives it, starts (N,) bool (their hidden state is reset
        first) -> (action (N, A) in [-1, 1], new hidden). deterministic: the Gaussian's mean;
        else pass a key. weights: the ω (R,) to fly for (see `weights`). shielded: pass the
        action through the safety filter (`jaxuav.safety`; default: unless the run's shield
        is "off")."""
        if not deterministic and key is None:
            raise ValueError("Policy.act: deterministic=False samples, so it needs a key")
        fn = _step_function(self._arch, deterministic)
        action, hidden = fn(self.params, self._input_weights(weights),
                            key if key is not None else jax.random.key(0), obs, hidden, starts)
        if self._shield_on(shielded, obs.shape[-1] == self._uav_obs_size):
            action = self.filter(obs, action)
        return action, hidden

    def filter(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """The safety filter with the run's shield_* settings: obs (N, O), action (N, 3) ->
        the safe action (N, 3)."""
        from jaxuav.safety import safety_filter

        if obs.shape[-1] != self._uav_obs_size:
            raise ValueError(f"Policy.filter: the safety filter reads UAVEnv observations of "
                             f"{self._uav_obs_size} numbers (this run's layout), got "
                             f"{obs.shape[-1]}")
        if self._filter_args is None:
            c = self.config
            self._filter_args = (c.env_params(), c.shield_params(), make_env(c).obs_layout)
        env_params, shield, layout = self._filter_args
        return _jitted(safety_filter, "layout")(obs, action, env_params, shield,
                                                layout=layout)[0]

    def rollout_fn(self, deterministic: bool = True, weights=None) -> Partial:
        """policy_fn(key, obs, hidden, done) -> (action, hidden) for `rollout_stats`; the
        parameters and ω are traced, so new values of either do not recompile."""
        return Partial(_step_function(self._arch, deterministic), self.params,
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
        """env with the run's safety filter in front of its actions (`jaxuav.safety`)."""
        from jaxuav.safety import Shielded

        return Shielded(env, self.config.shield_params())

    @functools.cached_property
    def _uav_obs_size(self) -> int:
        return make_env(self.config).obs_size

    def _shield_on(self, shielded: bool | None, uav: bool) -> bool:
        """Filter or not: as asked, else as the run's shield says, for UAVEnv inputs only
        (the filter reads UAVEnv observations; a policy of another env flies bare)."""
        return (self.config.shield != "off" and uav) if shielded is None else shielded

    def _flown(self, env, shielded: bool | None):
        uav = isinstance(env, UAVEnv)
        if shielded and not uav:
            raise ValueError(f"Policy: the safety filter flies UAVEnv only, not "
                             f"{type(env).__name__}")
        return self.shielded_env(env) if self._shield_on(shielded, uav) else env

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


class _Architecture(tuple):
    """What the actor's function depends on (hashable): one compiled act per architecture."""

    @classmethod
    def of(cls, config: Config, action_size: int, num_rewards: int) -> "_Architecture":
        num_weights = num_rewards if config.weights == "conditioned" else 0
        # Only the actor's own layers count: rnn="both" and "actor" give the same actor, as do
        # "critic" and "none", so their policies share one compiled act and rollout.
        recurrent = config.rnn in ("both", "actor")
        return cls(("actor" if recurrent else "none", config.cell if recurrent else None,
                    config.fc_size, config.rnn_size, config.activation,
                    config.init_log_std, action_size, num_weights))

    @property
    def cell(self) -> str | None:
        return self[1]


@functools.lru_cache(maxsize=None)
def _step_function(arch: _Architecture, deterministic: bool) -> Callable:
    rnn, cell, fc_size, rnn_size, activation, init_log_std, action_size, num_weights = arch
    config = Config(rnn=rnn, cell=cell or "lstm", fc_size=fc_size, rnn_size=rnn_size,
                    activation=activation, init_log_std=init_log_std)
    actor = make_agent(config, 1, action_size).actor

    @jax.jit
    def step(params, weights, key, obs, hidden, starts):
        if num_weights:  # the conditioned actor reads ω after the observation, as in training
            obs = jnp.concatenate([obs, jnp.broadcast_to(weights, (obs.shape[0], num_weights))],
                                  axis=-1)
        dist, hidden = actor.apply(params, hidden, obs[None], starts[None])
        action = dist.mode() if deterministic else dist.sample(seed=key)
        return jnp.clip(action[0], -1.0, 1.0), hidden

    return step


@functools.lru_cache(maxsize=None)
def _jitted(fn: Callable, static: str) -> Callable:
    return jax.jit(fn, static_argnames=(static,))


def load_policy(run_dir: str | Path, step: int | None = None, seed_index: int = 0
                ) -> tuple[Config, dict, int]:
    """(config saved with the run, actor parameters of one seed, checkpoint step)."""
    from jaxuav.mappo.trainer import Trainer, seed_keys

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise PolicyLoadError(f"{run_dir} does not exist; pass the directory that "
                              f"`python -m jaxuav.train --out DIR` wrote")
    if not (run_dir / "config.json").exists():
        raise PolicyLoadError(f"{run_dir} has no config.json: not a jaxuav run directory")
    config = from_dict(checkpoint.saved_config(run_dir))
    if not 0 <= seed_index < config.num_seeds:
        raise PolicyLoadError(f"{run_dir}: seed index {seed_index}, but the run trained "
                              f"{config.num_seeds} seed(s); use 0 to {config.num_seeds - 1}")
    mgr = checkpoint.manager(run_dir, config.keep_checkpoints)
    steps = sorted(mgr.all_steps())
    if not steps:
        mgr.close()
        raise PolicyLoadError(f"{run_dir} has no checkpoint yet; train longer or resume it "
                              f"with `python -m jaxuav.train --resume {run_dir}`")
    trainer = Trainer(config)
    # Shapes only, and of the parameters alone (tracing the whole init would trace the env).
    template = jax.eval_shape(jax.vmap(trainer.init_params), seed_keys(config))["actor"]

    def read_actor(s: int):
        checkpoint.read_meta(mgr, s)
        return checkpoint.restore_params(mgr, s, template, "params.actor")

    try:
        if step is None:  # the latest readable one, warning for each damaged one above it
            actor, step = checkpoint.load_latest(mgr, read_actor)
        elif step not in steps:
            raise PolicyLoadError(f"{run_dir} has no checkpoint {step}; available: {steps}")
        else:
            try:
                actor = read_actor(step)
            except checkpoint.CheckpointError as err:
                readable = [s for s in steps if s != step and _readable(read_actor, s)]
                raise PolicyLoadError(f"{run_dir}: {err}; readable checkpoints: "
                                      f"{readable or 'none'}") from err
    except checkpoint.CheckpointError as err:
        raise PolicyLoadError(f"{run_dir}: {err}") from err
    finally:
        mgr.close()
    actor = jax.tree.map(lambda x: x[seed_index], actor)
    return config, actor, step


def _readable(read, step: int) -> bool:
    try:
        read(step)
        return True
    except checkpoint.CheckpointError:
        return False

