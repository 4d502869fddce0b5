"""A trained policy outside the trainer: one object to load, act with and roll out.

    policy = Policy.load("runs/my-run")                # latest readable checkpoint, seed 0
    hidden = policy.init_hidden(num_uavs)
    action, hidden = policy.act(obs, hidden, starts)    # obs (N, O), starts (N,) bool
    stats = policy.rollout(env, params, key, episodes=100)

`act` runs one jitted function of plain arrays: it needs nothing from the trainer at run time,
so it can drive an autopilot loop from plain Python. Every evaluation path (`evaluate`, the
notebook, the latency benchmark) flies policies through this object.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
from jax.tree_util import Partial

from jaxuav import checkpoint
from jaxuav.config import Config, from_dict
from jaxuav.evaluation import rollout_episode, rollout_stats
from jaxuav.mappo.agent import make_agent
from jaxuav.networks import initial_hidden
from jaxuav.registry import make_env


class PolicyLoadError(RuntimeError):
    """The run directory or its checkpoint cannot give a policy; the message says why."""


class Policy:
    """The actor of one trained seed: its config, parameters and where they came from."""

    def __init__(self, config: Config, params: dict, action_size: int, step: int | None = None,
                 run_dir: Path | None = None, seed_index: int = 0):
        self.config, self.params, self.action_size = config, params, action_size
        self.step, self.run_dir, self.seed_index = step, run_dir, seed_index
        self._arch = _Architecture.of(config, action_size)

    @classmethod
    def load(cls, run_dir: str | Path, seed_index: int = 0, step: int | None = None
             ) -> "Policy":
        """Seed `seed_index` of a run, from checkpoint `step` (default: the latest readable
        one, with a warning for each damaged one above it)."""
        config, params, step = load_policy(run_dir, step, seed_index)
        return cls(config, params, make_env(config).action_size, step, Path(run_dir),
                   seed_index)

    def init_hidden(self, num_agents: int) -> tuple:
        """The actor's hidden state at an episode start, one row per agent."""
        return initial_hidden(self._arch.cell, num_agents, self.config.rnn_size)

    def act(self, obs: jax.Array, hidden: tuple, starts: jax.Array, key: jax.Array | None = None,
            deterministic: bool = True) -> tuple[jax.Array, tuple]:
        """obs (N, O), starts (N,) bool (their hidden state is reset first) -> (action
        (N, A) in [-1, 1], new hidden). deterministic: the Gaussian's mean; else pass a key."""
        if not deterministic and key is None:
            raise ValueError("Policy.act: deterministic=False samples, so it needs a key")
        fn = _step_function(self._arch, deterministic)
        return fn(self.params, key if key is not None else jax.random.key(0), obs, hidden,
                  starts)

    def rollout_fn(self, deterministic: bool = True) -> Partial:
        """policy_fn(key, obs, hidden, done) -> (action, hidden) for `rollout_stats`; the
        parameters are traced, so new weights of the same networks do not recompile."""
        return Partial(_step_function(self._arch, deterministic), self.params)

    def rollout(self, env, params, key: jax.Array, episodes: int, deterministic: bool = True
                ) -> dict:
        """Per-episode statistics of `episodes` episodes (see `rollout_stats`)."""
        return rollout_stats(env, self.rollout_fn(deterministic), key, episodes, params,
                             init_carry=self.init_hidden(env.num_agents))

    def episode(self, env, params, key: jax.Array, deterministic: bool = True):
        """One recorded episode (traj, final state) for pictures (see `rollout_episode`)."""
        return rollout_episode(env, self.rollout_fn(deterministic), key, params,
                               init_carry=self.init_hidden(env.num_agents))


class _Architecture(tuple):
    """What the actor's function depends on (hashable): one compiled act per architecture."""

    @classmethod
    def of(cls, config: Config, action_size: int) -> "_Architecture":
        return cls((config.rnn, config.cell, config.fc_size, config.rnn_size, config.activation,
                    config.init_log_std, action_size))

    @property
    def cell(self) -> str | None:
        return self[1] if self[0] in ("both", "actor") else None


@functools.lru_cache(maxsize=None)
def _step_function(arch: _Architecture, deterministic: bool) -> Callable:
    rnn, cell, fc_size, rnn_size, activation, init_log_std, action_size = arch
    config = Config(rnn=rnn, cell=cell, fc_size=fc_size, rnn_size=rnn_size,
                    activation=activation, init_log_std=init_log_std)
    actor = make_agent(config, 1, action_size).actor

    @jax.jit
    def step(params, key, obs, hidden, starts):
        dist, hidden = actor.apply(params, hidden, obs[None], starts[None])
        action = dist.mode() if deterministic else dist.sample(seed=key)
        return jnp.clip(action[0], -1.0, 1.0), hidden

    return step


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
    template = jax.eval_shape(jax.vmap(trainer.init), seed_keys(config)).params["actor"]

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

