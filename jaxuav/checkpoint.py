"""Orbax checkpoints of the full training state, with the config and format version beside it.

A checkpoint holds the RunnerState of every seed (parameters, optimiser state, env states,
recurrent hidden states, last observations and episode-start flags, the PRNG key as raw key
data, the update counter) and, as JSON, the resolved config, the package version and the
format version. Saves go through orbax's CheckpointManager, which writes into a temporary
directory and renames it when complete, so an interrupted save never damages the previous one.

A checkpoint found damaged (incomplete, or files unreadable) is never deleted and never loaded:
`set_aside` moves it to RUN_DIR/damaged_checkpoints/<step>-<reason>/ with a REASON.txt, out of
the manager's sight, so it neither counts toward keep_checkpoints nor blocks a new save at its
step.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any, Callable, TypeVar

import jax
import orbax.checkpoint as ocp
from jax.experimental import multihost_utils

import jaxuav
from jaxuav.config import PLACEMENT_KEYS

FORMAT_VERSION = 1
DAMAGED_DIR = "damaged_checkpoints"
T = TypeVar("T")


class CheckpointError(RuntimeError):
    """A checkpoint is missing, damaged, or does not belong to this run's config.

    `damaged` is True when its files are incomplete or unreadable (as opposed to readable but
    saved by another config or format version).
    """

    def __init__(self, message: str, damaged: bool = False):
        super().__init__(message)
        self.damaged = damaged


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


def step_dir(mgr: ocp.CheckpointManager, step: int) -> Path:
    return Path(str(mgr.directory)) / str(step)


def warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr, flush=True)


def set_aside(mgr: ocp.CheckpointManager, step: int, reason: str) -> Path:
    """Move checkpoint `step` to RUN_DIR/damaged_checkpoints/<step>-<n>/ (one rename, so a kill
    leaves it in one place or the other), write `reason` beside it, and forget the step.
    Returns the new path."""
    root = Path(str(mgr.directory)).parent / DAMAGED_DIR
    root.mkdir(exist_ok=True)
    n = 1
    while (root / f"{step}-{n}").exists():
        n += 1
    dst = root / f"{step}-{n}"
    if jax.process_index() == 0:  # one mover; the others wait for the move, then look again
        os.replace(step_dir(mgr, step), dst)
        (dst / "REASON.txt").write_text(reason + "\n")
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(f"jaxuav set aside {step}")
    mgr.reload()
    return dst


def save(mgr: ocp.CheckpointManager, step: int, state: Any, config_dict: dict,
         extra_meta: dict | None = None) -> None:
    """Save state at `step` (updates done) with its metadata; blocks until written and raises
    if the checkpoint did not come out complete. A checkpoint already at `step` (one left by an
    earlier attempt at these updates) is set aside first, so the new state is always saved.
    extra_meta: more JSON metadata saved beside it (e.g. the actor's spec)."""
    if step in mgr.all_steps():
        moved = set_aside(mgr, step, f"checkpoint {step}: replaced by a new save of update "
                                     f"{step} (it held an earlier attempt at these updates)")
        warn(f"checkpoint {step} already existed; moved it to {moved} and saving anew")
    meta = {"format_version": FORMAT_VERSION, "jaxuav_version": jaxuav.__version__,
            "update": int(step), "config": config_dict, "processes": jax.process_count(),
            **(extra_meta or {})}
    saved = mgr.save(step, args=ocp.args.Composite(
        state=ocp.args.StandardSave(_to_saveable(state)), meta=ocp.args.JsonSave(meta)),
        force=True)
    mgr.wait_until_finished()
    if not saved:
        raise CheckpointError(f"checkpoint {step}: the checkpoint manager declined to save it")
    check_complete(mgr, step)


def check_complete(mgr: ocp.CheckpointManager, step: int) -> None:
    """Raise CheckpointError if the step's directory lacks its commit markers (a save that
    never finished, or files removed since)."""
    root = step_dir(mgr, step)
    missing = [str(p.relative_to(root)) for p in
               (root / "commit_success.txt", root / "state" / "commit_success.txt",
                root / "meta" / "commit_success.txt") if not p.exists()]
    if missing:
        raise CheckpointError(f"checkpoint {step}: incomplete, missing {', '.join(missing)}",
                              damaged=True)


def read_meta(mgr: ocp.CheckpointManager, step: int) -> dict:
    """The step's metadata, checked for completeness and format version."""
    check_complete(mgr, step)
    try:
        meta = mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta
    except Exception as err:  # orbax raises several types for missing or damaged files
        raise CheckpointError(f"checkpoint {step}: metadata unreadable ({err})",
                              damaged=True) from err
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint {step}: format version {meta.get('format_version')} "
                              f"but this jaxuav reads version {FORMAT_VERSION}")
    return meta


def load_latest(mgr: ocp.CheckpointManager, load: Callable[[int], T],
                set_aside_damaged: bool = False) -> tuple[T, int]:
    """(load(step), step) for the newest step that loads, warning for each newer one that
    does not; with `set_aside_damaged`, damaged ones are moved aside as they are met (a
    resumed run must be able to save at their steps). Raises CheckpointError if none loads."""
    errors = []
    for step in sorted(mgr.all_steps(), reverse=True):
        try:
            return load(step), step
        except CheckpointError as err:
            errors.append(str(err))
            if err.damaged and set_aside_damaged:
                moved = set_aside(mgr, step, str(err))
                warn(f"{err}; moved it to {moved} (kept for inspection, never loaded); "
                     f"trying an earlier checkpoint")
            else:
                warn(f"{err}; trying an earlier checkpoint")
    if not errors:
        raise CheckpointError("no checkpoint in this run directory")
    raise CheckpointError("no usable checkpoint:\n  " + "\n  ".join(errors))


def restore(mgr: ocp.CheckpointManager, step: int, template: Any, config_dict: dict,
            normalise: Callable[[dict], dict] = lambda saved: saved) -> Any:
    """The state saved at `step`, checked against this run's config (the saved one read
    through `normalise`, which brings an older version's form to this one's) and the
    template's shapes and dtypes; raises CheckpointError naming the step and the problem."""
    meta = read_meta(mgr, step)
    processes = meta.get("processes", 1)
    if processes != jax.process_count():
        raise CheckpointError(f"checkpoint {step}: saved by a run of {processes} process(es), "
                              f"but this run has {jax.process_count()} (--num-processes); "
                              f"resume it with {processes}")
    saved = normalise(meta.get("config", {}))
    # Placement (the device count) may change between a save and a restore.
    diff = sorted(k for k in set(saved) | set(config_dict)
                  if k not in PLACEMENT_KEYS and saved.get(k) != config_dict.get(k))
    if diff:
        raise CheckpointError(f"checkpoint {step}: saved with a different config (differs in: "
                              f"{', '.join(diff)})")
    expected = _to_saveable(template)
    try:
        found = read_array_metadata(mgr, step)
    except Exception as err:
        raise CheckpointError(f"checkpoint {step}: array metadata unreadable ({err})",
                              damaged=True) from err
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
                              f"({type(err).__name__}: {str(err)[:300]})",
                              damaged=True) from err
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
        raise CheckpointError(f"checkpoint {step}: array metadata unreadable ({err})",
                              damaged=True) from err
    bad = sorted(k for k, x in expected.items()
                 if k not in found or tuple(found[k].shape) != tuple(x.shape))
    if bad:
        raise CheckpointError(f"checkpoint {step}: the networks do not match this config "
                              f"({', '.join(bad[:4])}{' ...' if len(bad) > 4 else ''})")
    try:
        arrays = mgr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore()))
    except Exception as err:
        raise CheckpointError(f"checkpoint {step}: arrays unreadable "
                              f"({type(err).__name__}: {str(err)[:300]})",
                              damaged=True) from err
    flat, treedef = jax.tree_util.tree_flatten_with_path(template)
    return jax.tree_util.tree_unflatten(
        treedef, [jax.numpy.asarray(arrays.state[f"{prefix}.{_name(p)}"]) for p, _ in flat])


def read_array_metadata(mgr: ocp.CheckpointManager, step: int) -> dict:
    """{leaf name: metadata with .shape and .dtype} of the arrays saved at `step`."""
    return dict(mgr.item_metadata(step)["state"])


def saved_config(run_dir: str | Path) -> dict:
    path = Path(run_dir) / "config.json"
    return json.loads(path.read_text())
