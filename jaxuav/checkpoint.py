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


def _name(path) -> str:
    parts = []
    for entry in path:
        for attr in ("key", "name", "idx"):
            if hasattr(entry, attr):
                parts.append(str(getattr(entry, attr)))
                break
    return ".".join(parts)


def _to_saveable(state: Any) -> dict[str, jax.Array]:
    """A flat {leaf name: array} dict of the state; PRNG keys become raw uint32 key data.

    Zero-size leaves (e.g. obstacles of a scenario without any) are left out: orbax cannot
    store them, and the template restores them.
    """
    state = state.replace(key=jax.random.key_data(state.key))
    flat = jax.tree_util.tree_flatten_with_path(state)[0]
    return {_name(p): x for p, x in flat if x.size > 0}


def _from_saveable(arrays: dict[str, jax.Array], template: Any) -> Any:
    template = template.replace(key=jax.random.key_data(template.key))
    flat, treedef = jax.tree_util.tree_flatten_with_path(template)
    leaves = [arrays[_name(p)] if x.size > 0 else x for p, x in flat]
    state = jax.tree_util.tree_unflatten(treedef, leaves)
    return state.replace(key=jax.random.wrap_key_data(state.key))


def manager(run_dir: str | Path, keep: int) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True)
    handlers = {"state": ocp.StandardCheckpointHandler(), "meta": ocp.JsonCheckpointHandler()}
    return ocp.CheckpointManager(Path(run_dir).absolute() / "checkpoints", options=options,
                                 item_handlers=handlers)


def save(mgr: ocp.CheckpointManager, step: int, state: Any, config_dict: dict) -> None:
    """Save state at `step` (updates done) with its metadata; blocks until written."""
    meta = {"format_version": FORMAT_VERSION, "jaxuav_version": jaxuav.__version__,
            "update": int(step), "config": config_dict}
    mgr.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(_to_saveable(state)),
                                           meta=ocp.args.JsonSave(meta)))
    mgr.wait_until_finished()


def check_complete(mgr: ocp.CheckpointManager, step: int) -> None:
    """Raise CheckpointError if the step's directory lacks its commit markers (a save that
    never finished, or files removed since)."""
    step_dir = Path(mgr.directory) / str(step)
    missing = [str(p.relative_to(step_dir)) for p in
               (step_dir / "commit_success.txt", step_dir / "state" / "commit_success.txt",
                step_dir / "meta" / "commit_success.txt") if not p.exists()]
    if missing:
        raise CheckpointError(f"checkpoint {step}: incomplete, missing {', '.join(missing)}")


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
    expected = _to_saveable(template)
    try:
        found = read_array_metadata(mgr, step)
    except Exception as err:
        raise CheckpointError(f"checkpoint {step}: array metadata unreadable ({err})") from err
    missing = sorted(set(expected) - set(found))
    extra = sorted(set(found) - set(expected))
    wrong = sorted(k for k in set(expected) & set(found)
                   if tuple(found[k].shape) != tuple(expected[k].shape)
                   or found[k].dtype != expected[k].dtype)
    if missing or extra or wrong:
        details = [f"{label}: {', '.join(keys[:4])}{' ...' if len(keys) > 4 else ''}"
                   for label, keys in (("missing", missing), ("unexpected", extra),
                                       ("other shape or dtype", wrong)) if keys]
        raise CheckpointError(f"checkpoint {step}: does not match this run's state "
                              f"({'; '.join(details)})")
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, expected)
    try:
        restored = mgr.restore(step, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(abstract))).state
    except Exception as err:
        raise CheckpointError(f"checkpoint {step}: arrays unreadable "
                              f"({type(err).__name__}: {str(err)[:300]})") from err
    return _from_saveable(restored, template)


def restore_params(mgr: ocp.CheckpointManager, step: int, template: Any, prefix: str) -> Any:
    """Only the arrays under `prefix` (e.g. "params.actor"), shaped like `template`, which is
    that subtree of a RunnerState; the rest of the checkpoint (env states, optimiser) may
    come from another version of the state and is not read into it."""
    expected = {f"{prefix}.{_name(p)}": x for p, x in
                jax.tree_util.tree_flatten_with_path(template)[0]}
    try:
        found = read_array_metadata(mgr, step)
    except Exception as err:
        raise CheckpointError(f"checkpoint {step}: array metadata unreadable ({err})") from err
    bad = sorted(k for k, x in expected.items()
                 if k not in found or tuple(found[k].shape) != tuple(x.shape))
    if bad:
        raise CheckpointError(f"checkpoint {step}: the networks do not match this config "
                              f"({', '.join(bad[:4])}{' ...' if len(bad) > 4 else ''})")
    try:
        arrays = mgr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore()))
    except Exception as err:
        raise CheckpointError(f"checkpoint {step}: arrays unreadable "
                              f"({type(err).__name__}: {str(err)[:300]})") from err
    flat, treedef = jax.tree_util.tree_flatten_with_path(template)
    return jax.tree_util.tree_unflatten(
        treedef, [jax.numpy.asarray(arrays.state[f"{prefix}.{_name(p)}"]) for p, _ in flat])


def read_array_metadata(mgr: ocp.CheckpointManager, step: int) -> dict:
    """{leaf name: metadata with .shape and .dtype} of the arrays saved at `step`."""
    return dict(mgr.item_metadata(step)["state"])


def saved_config(run_dir: str | Path) -> dict:
    path = Path(run_dir) / "config.json"
    return json.loads(path.read_text())
