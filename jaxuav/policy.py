"""Trained policies outside the trainer: load a run's actor and act with it.

    config, params = load_policy("runs/my-run")          # latest checkpoint, seed 0
    act = make_act(config, deterministic=True)
    hidden = initial_actor_hidden(config, num_uavs)       # per UAV
    action, hidden = act(params, obs, hidden, starts)     # obs (N, O), starts (N,) bool

`act` is a pure jitted function of plain arrays: it needs nothing from the trainer at run
time, so it can drive an autopilot loop from plain Python.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp

from jaxuav import checkpoint
from jaxuav.config import Config, from_dict
from jaxuav.mappo.agent import make_agent
from jaxuav.networks import initial_hidden


class PolicyLoadError(RuntimeError):
    """The run directory or its checkpoint cannot give a policy; the message says why."""


def load_policy(run_dir: str | Path, step: int | None = None, seed_index: int = 0
                ) -> tuple[Config, dict, int]:
    """(config saved with the run, actor parameters of one seed, checkpoint step)."""
    from jaxuav.runner import seed_keys
    from jaxuav.train import Trainer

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


def initial_actor_hidden(config: Config, num_uavs: int) -> tuple:
    """The actor's hidden state at an episode start, one row per UAV."""
    agent = make_agent(config)
    return initial_hidden(agent.actor_cell, num_uavs, config.rnn_size)


def make_act(config: Config, deterministic: bool = True) -> Callable:
    """act(actor_params, obs (N, O), hidden, starts (N,) bool[, key]) -> (action (N, 3), hidden).

    starts marks UAVs whose observation opens a new episode (their hidden state is reset).
    deterministic=True takes the Gaussian's mean; otherwise pass a PRNG key to sample. Actions
    are clipped to [-1, 1], as the env would.
    """
    actor = make_agent(config).actor

    @jax.jit
    def act(params, obs, hidden, starts, key=None):
        dist, hidden = actor.apply(params, hidden, obs[None], starts[None])
        action = dist.mode() if deterministic else dist.sample(seed=key)
        return jnp.clip(action[0], -1.0, 1.0), hidden

    return act
