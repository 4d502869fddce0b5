"""Orbax checkpoints of the full training state, with the config and format version beside it.

A checkpoint holds the RunnerState of every seed (parameters, optimiser state, env states,
recurrent hidden states, last observations and episode-start flags, the PRNG key as raw key
data, the update counter) and, as JSON, the resolved config, the package version and the
format version. Saves go through orbax's CheckpointManager, which writes into a temporary
directory and renames it when complete, so an interrupted save never damages the previous one.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp

import jaxuav

FORMAT_VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint is missing, damaged, or does not belong to this run's config."""


def _to_saveable(state: Any) -> Any:
    """PRNG key arrays become their raw uint32 key data (orbax stores plain arrays)."""
    return state.replace(key=jax.random.key_data(state.key))


def _from_saveable(state: Any) -> Any:
    return state.replace(key=jax.random.wrap_key_data(state.key))


def manager(run_dir: str | Path, keep: int) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True)
    return ocp.CheckpointManager(Path(run_dir).absolute() / "checkpoints", options=options)


def save(mgr: ocp.CheckpointManager, step: int, state: Any, config_dict: dict) -> None:
    """Save state at `step` (updates done) with its metadata; blocks until written."""
    meta = {"format_version": FORMAT_VERSION, "jaxuav_version": jaxuav.__version__,
            "update": int(step), "config": config_dict}
    mgr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(_to_saveable(state)),
                                           meta=ocp.args.JsonSave(meta)))
    mgr.wait_until_finished()


def read_meta(mgr: ocp.CheckpointManager, step: int) -> dict:
    return mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta


def restore(mgr: ocp.CheckpointManager, step: int, template: Any, config_dict: dict) -> Any:
    """The state saved at `step`, checked against this run's config and the template's
    shapes and dtypes; raises CheckpointError naming the step and the problem."""
    try:
        meta = read_meta(mgr, step)
    except Exception as err:  # orbax raises several types for missing or damaged files
        raise CheckpointError(f"checkpoint {step}: metadata unreadable ({err})") from err
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint {step}: format version {meta.get('format_version')} "
                              f"but this jaxuav reads version {FORMAT_VERSION}")
    if meta.get("config") != config_dict:
        diff = sorted(k for k in set(meta.get("config", {})) | set(config_dict)
                      if meta.get("config", {}).get(k) != config_dict.get(k))
        raise CheckpointError(f"checkpoint {step}: saved with a different config (differs in: "
                              f"{', '.join(diff)})")
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, _to_saveable(template))
    try:
        restored = mgr.restore(step, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(abstract))).state
    except Exception as err:
        raise CheckpointError(f"checkpoint {step}: arrays unreadable or of the wrong shape "
                              f"({type(err).__name__}: {str(err)[:300]})") from err
    bad = [jax.tree_util.keystr(p) for p, a, b in _zip_with_path(restored, abstract)
           if a.shape != b.shape or a.dtype != b.dtype]
    if bad:
        raise CheckpointError(f"checkpoint {step}: shapes or dtypes differ at {', '.join(bad[:5])}")
    return _from_saveable(restored)


def _zip_with_path(a: Any, b: Any):
    flat_a = jax.tree_util.tree_flatten_with_path(a)[0]
    flat_b = jax.tree.leaves(b)
    return [(p, x, y) for (p, x), y in zip(flat_a, flat_b)]


def saved_config(run_dir: str | Path) -> dict:
    path = Path(run_dir) / "config.json"
    return json.loads(path.read_text())
