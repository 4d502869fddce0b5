"""JAX releases known to compute wrong numbers for programs like jaxuav's, and the warning a user
of one gets.

jax/jaxlib 0.10.2 miscompiles on CPU: under `jax.jit`, a vmapped matrix-vector product followed
by a reduction returns wrong values once the vmapped axis is large (upstream jax issue 39103;
XLA:CPU's YNNPACK reduction fusion, new in that release). pyproject.toml excludes it, but an
environment can still hold it (pinned by another package, or installed with --no-deps), so
importing jaxuav checks the installed versions without importing JAX and warns once.
`tests/package/test_jax_release.py` checks the pattern itself, and jaxuav's own env step and training
update at a batch above the breaking size, on whatever JAX is installed.
"""

from __future__ import annotations

import warnings
from importlib import metadata

# release: what is wrong with it (jax and jaxlib are both checked: the bug is in jaxlib's
# compiler, and jax pins its jaxlib, but an environment can be forced to mix them)
KNOWN_BAD = {
    "0.10.2": ("its CPU compiler silently miscompiles a vmapped matrix-vector product followed "
               "by a reduction once the batch passes about 32,768 rows (jax issue 39103), a "
               "pattern jaxuav's env and networks are made of"),
}
FIX = 'pip install "jax>=0.10.1,!=0.10.2,<0.11" "jaxlib>=0.10.1,!=0.10.2,<0.11"'


class KnownBadJaxWarning(RuntimeWarning):
    """The installed jax or jaxlib is a release known to compute wrong numbers."""


def installed_versions() -> dict[str, str | None]:
    """{"jax": version, "jaxlib": version}, None for one that is not installed."""
    out = {}
    for name in ("jax", "jaxlib"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def problems(versions: dict[str, str | None]) -> list[str]:
    """One sentence per known-bad release installed, naming the packages that carry it."""
    out = []
    for release, why in KNOWN_BAD.items():
        names = [f"{name} {version}" for name, version in versions.items() if version == release]
        if names:
            out.append(f"{' and '.join(names)} installed: {why}")
    return out


def warn_if_known_bad(versions: dict[str, str | None] | None = None) -> list[str]:
    """Warn (KnownBadJaxWarning) when a known-bad jax or jaxlib is installed, naming the
    problem and the fix; returns the problems found (empty when none)."""
    found = problems(installed_versions() if versions is None else versions)
    if found:
        warnings.warn(f"jaxuav: {'; '.join(found)}. Results may be silently wrong. "
                      f"Fix: {FIX}", KnownBadJaxWarning, stacklevel=2)
    return found
