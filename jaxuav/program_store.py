"""Programs traced once and kept on disk as StableHLO (`jax.export`), for every later process.

Tracing and lowering a training chunk is seconds of Python in every process (the smoke config's
chunk: 5,474 equations, about 2.5 s), even where XLA's persistent cache then returns the
compiled code. A stored program skips both: it is read back (milliseconds), wrapped (0.1 s)
and compiled, which XLA's cache answers. Every program goes through its exported form, the one
a process has just traced as well, so a process that traced a program and one that read it run
the very same code, bit for bit.

Programs are kept where XLA's persistent cache is switched on (`jax_compilation_cache_dir`), in
its subfolder `jaxuav-programs`, and nowhere otherwise. An entry is keyed on what its caller
says the program traces, the types of its inputs, the source of jaxuav and of the modules that
define the caller's classes, the releases of the libraries it is traced through, and the JAX
options that change tracing. So a changed line of code or a new release is a miss, never a
stale program. A caller that takes functions as inputs names them by `function_identity`
(`named` marks a closure with what it closes over), and only functions with one are stored.
An entry that cannot be read is traced again and replaced. The folder keeps at
most `MAX_ENTRIES`, least recently used out. Entries are pickles (the output's tree refers to
its classes by name), trusted like the compiled code in XLA's cache beside them.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import inspect
import os
import pickle
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
from jax import export
from jax.tree_util import Partial

FOLDER = "jaxuav-programs"
MAX_ENTRIES = 2048  # a run of the test suite reads about 120-180 (13-21 MB)
FORMAT = 1
# Libraries a program may be traced through; their releases are part of every key.
TRACED_THROUGH = ("jax", "jaxlib", "flax", "optax", "distrax", "chex", "jaxmarl", "crazyflow")
# JAX options that change what tracing produces.
TRACING_OPTIONS = ("jax_enable_x64", "jax_default_prng_impl", "jax_threefry_partitionable",
                   "jax_default_matmul_precision", "jax_numpy_rank_promotion",
                   "jax_numpy_dtype_promotion", "jax_enable_checks")


def folder() -> Path | None:
    """Where programs are kept: beside XLA's persistent cache, or None where it is off."""
    root = jax.config.jax_compilation_cache_dir
    return Path(root) / FOLDER if root else None


_BESIDE_XLA = object()


def compile_program(fn: Callable, args: Sequence[Any], identity: str | None,
                    owners: Sequence[type] = (), donate_argnums: tuple[int, ...] = (),
                    root: Path | None | object = _BESIDE_XLA) -> Callable:
    """fn compiled for `args` (pytrees of arrays and Python scalars), through its stored form.

    identity: everything fn's trace depends on that the types of `args` do not show (its
    caller's config, env, ...), a string the same in every process; None: not stored.
    owners: classes whose modules fn is traced from (the env's, the algorithm's), beside
    jaxuav's own. root: the store's folder (default `folder()`; None: nothing stored).
    Returns a function of arguments shaped like `args` (the donated ones are consumed) that
    gives fn's outputs."""
    leaves, in_tree = jax.tree.flatten(tuple(args))
    avals = [jax.typeof(x) for x in leaves]
    starts = [0]
    for a in args:
        starts.append(starts[-1] + len(jax.tree.leaves(a)))
    donated = tuple(i for n in donate_argnums for i in range(starts[n], starts[n + 1]))
    if root is _BESIDE_XLA:
        root = folder()
    path = None
    if root is not None and identity is not None:
        path = root / f"{_key(identity, avals, owners)}.program"
    entry = _read(path) if path is not None else None
    if entry is None:
        entry = _export(fn, in_tree, avals)
        if entry is None:  # not exportable (a host callback, say): compiled as it is
            return jax.jit(fn, donate_argnums=donate_argnums).lower(*args).compile()
        if path is not None:
            _write(path, entry)
    exported, out_tree = entry
    compiled = jax.jit(exported.call, donate_argnums=donated).lower(*leaves).compile()

    def call(*call_args):
        return jax.tree.unflatten(out_tree, compiled(*jax.tree.leaves(tuple(call_args))))

    return call


IDENTITY = "program_identity"  # the attribute `named` sets


def named(fn: Callable, identity: str) -> Callable:
    """fn, marked with what its trace depends on besides its arguments' types and jaxuav's
    source (for a closure: what it closes over), so programs that call it can be stored."""
    setattr(fn, IDENTITY, identity)
    return fn


def function_identity(fn: Any) -> str | None:
    """What `fn` traces, the same in every process: its `named` identity; for a
    functools.partial, its function's and its arguments' reprs; for a function of jaxuav's
    own modules without a closure, its name (the source digest covers its code). None for
    anything else (a lambda, a closure, another library's function): it cannot be stored."""
    marked = getattr(fn, IDENTITY, None)
    if marked is not None:
        return marked
    # jax's Partial keeps a functools.partial it is given inside a shim of its own.
    if isinstance(fn, functools.partial) or type(fn).__name__ == "_HashableCallableShim":
        inner = function_identity(fn.func)
        bound = repr((fn.args, sorted(fn.keywords.items())))
        return None if inner is None or " at 0x" in bound else f"partial({inner}, {bound})"
    qualname = getattr(fn, "__qualname__", "")
    if (inspect.isfunction(fn) and fn.__closure__ is None and "<" not in qualname
            and fn.__module__.split(".")[0] == "jaxuav"):
        return f"{fn.__module__}.{qualname}"
    return None


def tree_identity(tree: Any) -> str | None:
    """The structure of `tree` (what the types of its leaves do not show), every
    `jax.tree_util.Partial` in it by its function's identity; None where a function has none."""
    leaves, treedef = jax.tree.flatten(tree, is_leaf=lambda x: isinstance(x, Partial))
    parts = []
    for leaf in leaves:
        if not isinstance(leaf, Partial):
            try:
                jax.typeof(leaf)
            except TypeError:  # not an array: a program cannot take it as an input
                return None
            parts.append("*")
            continue
        fn, bound = function_identity(leaf.func), tree_identity((leaf.args, leaf.keywords))
        if fn is None or bound is None:
            return None
        parts.append(f"Partial({fn}, {bound})")
    out = f"{treedef} {parts}"
    return None if " at 0x" in out else out


def _export(fn: Callable, in_tree, avals: list) -> tuple[export.Exported, Any] | None:
    """fn traced and lowered for `avals`, with its output's tree; None where the program
    cannot be exported: a host callback or a custom call that only this process could run."""
    out_tree = None

    def flat(*xs):
        nonlocal out_tree
        out, out_tree = jax.tree.flatten(fn(*jax.tree.unflatten(in_tree, xs)))
        return out

    specs = [jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type) for a in avals]
    try:
        exported = export.export(jax.jit(flat))(*specs)
    except NotImplementedError:  # export refuses host callbacks; fn's own errors come up
        return None              # again where it is compiled as it is
    except ValueError as err:  # a custom call without a stable target
        if "Cannot serialize" not in str(err):
            raise
        return None
    return exported, out_tree


def _key(identity: str, avals: list, owners: Sequence[type]) -> str:
    h = hashlib.sha256()
    for part in (FORMAT, identity, [str(a) for a in avals], _source(tuple(owners)),
                 _releases(), [(o, str(jax.config.values.get(o))) for o in TRACING_OPTIONS],
                 jax.default_backend()):
        h.update(repr(part).encode())
    return h.hexdigest()[:40]


@functools.cache
def _releases() -> tuple:
    out = []
    for dist in TRACED_THROUGH:
        try:
            out.append((dist, importlib.metadata.version(dist)))
        except importlib.metadata.PackageNotFoundError:
            out.append((dist, None))
    return tuple(out)


@functools.cache
def _source(owners: tuple[type, ...]) -> str:
    """A digest of jaxuav's source and of the modules defining `owners` and their bases (by
    name and content, so a clone of the same code elsewhere finds the same programs)."""
    package = Path(__file__).resolve().parent
    files = {str(p.relative_to(package)): p for p in package.rglob("*.py")}
    for owner in owners:
        for cls in inspect.getmro(owner):
            path = getattr(sys.modules.get(cls.__module__), "__file__", None)
            if path and path.endswith(".py") and package not in Path(path).resolve().parents:
                files[cls.__module__] = Path(path)
    h = hashlib.sha256()
    for name in sorted(files):
        h.update(name.encode())
        h.update(files[name].read_bytes())
    return h.hexdigest()


def _read(path: Path):
    try:
        blob = path.read_bytes()
    except OSError:
        return None
    try:
        fmt, exported, out_tree = pickle.loads(blob)
        if fmt != FORMAT:
            return None
        entry = export.deserialize(bytearray(exported)), out_tree
    except Exception:  # damaged, or written by other code: traced again, then replaced
        return None
    try:
        os.utime(path)  # recently used
    except OSError:
        pass
    return entry


def _write(path: Path, entry) -> None:
    """Atomically (written aside, then renamed), so a reader never sees half an entry; a
    folder that cannot be written only costs the next process a trace."""
    exported, out_tree = entry
    try:
        blob = pickle.dumps((FORMAT, exported.serialize(), out_tree))
    except Exception:  # an output tree that cannot be pickled: kept in this process only
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".", suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(blob)
        os.replace(tmp, path)
        _evict(path.parent)
    except OSError:
        return


def _evict(root: Path) -> None:
    """The least recently used entries past MAX_ENTRIES, and what writers that were killed
    left aside over an hour ago."""
    entries = sorted(root.glob("*.program"), key=lambda p: p.stat().st_mtime)
    stale = [p for p in root.glob(".*.tmp") if time.time() - p.stat().st_mtime > 3600]
    for path in entries[:max(0, len(entries) - MAX_ENTRIES)] + stale:
        path.unlink(missing_ok=True)
