"""Shared test configuration.

The environment tests jit-compile each distinct function once per module (module-scoped
fixtures); hypothesis examples then reuse those compiled functions, so per-example deadlines are
meaningless (the first example may include a compile) and are disabled.
"""

from __future__ import annotations

import os

# Keep XLA's CPU thread pool small on CI-sized machines (2 cores) unless the caller says otherwise.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")

from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile(
    "jaxuav",
    deadline=None,
    derandomize=True,  # reproducible examples: a failure reproduces on every run
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("jaxuav")
