"""Where a policy comes from and goes to: a run directory's checkpoint, one policy file, or
the training state a run has just left in memory.

A policy file (`Policy.save`) is msgpack: the format name, the run's config, the actor's spec
(`ActorSpec`), the checkpoint step and the actor's parameters. Files of the first format (no
spec) are read too: their spec is derived from their config. Checkpoints hold the actor's
spec in their metadata (older ones: derived likewise).
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
from flax import serialization

from jaxuav import checkpoint, rundir
from jaxuav.algorithms import make_algorithm
from jaxuav.config import Config, ConfigError, from_dict
from jaxuav.networks import ActorSpec

POLICY_FORMAT = "jaxuav-policy-2"  # of the file Policy.save writes
READABLE_FORMATS = ("jaxuav-policy-1", POLICY_FORMAT)  # -1: no actor spec (derived)


class PolicyLoadError(RuntimeError):
    """The run directory or its checkpoint cannot give a policy; the message says why."""


POLICY_FILE = "policy.msgpack"  # the name `Policy.save` is given in an experiment's cell


def policy_file(path: Path) -> Path | None:
    """The saved policy file `path` names (the file, or a folder holding policy.msgpack and
    no run config, as an experiment's cell does), or None for a run directory."""
    if path.is_file():
        return path
    if path.is_dir() and not (path / rundir.CONFIG).exists() and (path / POLICY_FILE).is_file():
        return path / POLICY_FILE
    return None


def derived_spec(config: Config) -> ActorSpec:
    """The spec of the actor `config` trains (for files and checkpoints saved before specs)."""
    return make_algorithm(config).actor_spec()


def write_policy(policy, path: str | Path) -> None:
    blob = {"format": POLICY_FORMAT, "config": json.dumps(policy.config.to_dict()),
            "actor_spec": json.dumps(policy.spec.to_dict()),
            "step": -1 if policy.step is None else int(policy.step),
            "params": serialization.to_state_dict(jax.device_get(policy.params))}
    rundir.write_atomic(Path(path), serialization.msgpack_serialize(blob))


def read_policy(cls, path: str | Path):
    """`cls` (Policy) from the file `write_policy` wrote."""
    path = Path(path)
    try:
        blob = serialization.msgpack_restore(path.read_bytes())
        if blob.get("format") not in READABLE_FORMATS:
            raise ValueError(f"format {blob.get('format')!r}, expected one of "
                             f"{', '.join(READABLE_FORMATS)}")
        config = from_dict(json.loads(blob["config"]))
        spec = (ActorSpec.from_dict(json.loads(blob["actor_spec"])) if "actor_spec" in blob
                else derived_spec(config))
    except FileNotFoundError:
        raise PolicyLoadError(f"{path} does not exist") from None
    except Exception as err:  # msgpack, JSON or config errors: the file is damaged
        raise PolicyLoadError(f"{path} is not a saved jaxuav policy ({err})") from err
    step = int(blob["step"])
    return cls(config, spec, jax.tree.map(jnp.asarray, blob["params"]),
               None if step < 0 else step)


def load_policy(cls, run_dir: str | Path, step: int | None = None, seed_index: int = 0):
    """`cls` (Policy) of seed `seed_index` of a run, from checkpoint `step` (default: the
    latest readable one, warning for each damaged one above it)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise PolicyLoadError(f"{run_dir} does not exist; pass the directory that "
                              f"`python -m jaxuav.train --out DIR` wrote")
    if not (run_dir / rundir.CONFIG).exists():
        raise PolicyLoadError(f"{run_dir} has no config.json: not a jaxuav run directory")
    try:
        config = from_dict(checkpoint.saved_config(run_dir))
    except (ConfigError, ValueError) as err:
        raise PolicyLoadError(f"{run_dir}/config.json: {err}") from err
    if not 0 <= seed_index < config.num_seeds:
        raise PolicyLoadError(f"{run_dir}: seed index {seed_index}, but the run trained "
                              f"{config.num_seeds} seed(s); use 0 to {config.num_seeds - 1}")
    mgr = checkpoint.manager(run_dir, config.keep_checkpoints)
    steps = sorted(mgr.all_steps())
    if not steps:
        mgr.close()
        raise PolicyLoadError(f"{run_dir} has no checkpoint yet; train longer or resume it "
                              f"with `python -m jaxuav.train --resume {run_dir}`")
    algorithm = make_algorithm(config)
    template = algorithm.actor_template()
    specs = {}

    def read_actor(s: int):
        meta = checkpoint.read_meta(mgr, s)
        specs[s] = meta.get("actor_spec")
        return checkpoint.restore_params(mgr, s, template, algorithm.actor_path)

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
    spec = (ActorSpec.from_dict(specs[step]) if specs.get(step) else algorithm.actor_spec())
    actor = jax.tree.map(lambda x: x[seed_index], actor)
    return cls(config, spec, actor, step, run_dir, seed_index)


def policy_of_state(cls, config: Config, algorithm, state, step: int, run_dir: Path | None,
                    seed_index: int = 0):
    """`cls` (Policy) of seed `seed_index` from a training state in memory (seeds on axis 0)
    that `algorithm` (trained with `config`) left after `step` updates: the policy that
    `load_policy` reads back from the checkpoint of that state, without reading it."""
    actor = jax.tree.map(lambda x: jnp.asarray(jax.device_get(x)[seed_index]),
                         algorithm.actor_params(state))
    return cls(config, algorithm.actor_spec(), actor, step, run_dir, seed_index)


def _readable(read, step: int) -> bool:
    try:
        read(step)
        return True
    except checkpoint.CheckpointError:
        return False


__all__ = ["PolicyLoadError", "POLICY_FORMAT", "load_policy", "policy_of_state", "read_policy",
           "write_policy", "derived_spec"]
