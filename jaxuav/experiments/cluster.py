"""Cells of a grid as tasks on a Ray cluster (`python -m jaxuav.experiments NAME --ray ...`).

Each pending cell is one Ray task with its resources declared (`--cell-cpus`, `--cell-gpus`);
the task runs the cell exactly as the local runner does (`Store.run`: the cell's lock, its
checkpoints, its record), so the results folder must be on storage every node sees at the
same path. Finished cells are skipped and interrupted ones resumed as in local mode, and a
folder filled partly by Ray and partly locally is one folder. Ray is an optional extra
(`pip install 'jaxuav[ray]'`); nothing else imports it.
"""

from __future__ import annotations

import os
from pathlib import Path

from jaxuav.devices import wait_for
from jaxuav.experiments.grid import Cell, GridError, Store


def _run_cell(store: Store, cell: Cell, cache_dir: str):
    """A cell inside a Ray worker: the folder's compilation cache, then the local path."""
    import jax

    if not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return store.run(cell)


class RayCells:
    """Runs cells as Ray tasks. address: "local" starts a Ray instance on this machine (all
    its cores), "auto" joins the one `ray start` runs here (or RAY_ADDRESS), anything else
    is a cluster's HOST:PORT (or ray://HOST:PORT)."""

    def __init__(self, address: str, cpus: float = 1.0, gpus: float = 0.0,
                 timeout_s: float = 30.0):
        try:
            import ray
        except ImportError:
            raise GridError("--ray needs Ray: pip install 'jaxuav[ray]'") from None
        self.ray = ray
        if address not in ("local", "auto"):
            host_port = address.split("://", 1)[-1]
            wait_for(host_port, timeout_s, "--ray", "this process",
                     "no Ray cluster listens there; start one with `ray start --head`, or "
                     "check the address")
        if address == "local":
            # Ray starts its workers at nice 15 (to keep a shared node's driver responsive);
            # on this machine the cells are the work, so they run at the local runner's
            # priority. Beside another busy process a niced cell ran 3-4x slower.
            os.environ.setdefault("RAY_worker_niceness", "0")
        # A cluster's workers get this process's XLA flags and cache directory as a runtime
        # env. A local instance's workers are started from this process and inherit them; a
        # runtime env there would only make Ray start a second set of workers (and their
        # setup processes) beside the ones it starts at init.
        runtime_env = None if address == "local" else {"env_vars": _jax_env()}
        try:
            ray.init(address=None if address == "local" else address,
                     runtime_env=runtime_env, log_to_driver=False,
                     include_dashboard=False if address == "local" else None,
                     configure_logging=False)
        except (ConnectionError, RuntimeError, ValueError) as err:
            raise GridError(f"--ray: no Ray cluster at {address} "
                            f"({type(err).__name__}: {str(err).splitlines()[0]})") from None
        self.task = ray.remote(num_cpus=cpus, num_gpus=gpus, max_retries=0)(_run_cell)

    def submit(self, store: Store, cell: Cell):
        cache = os.environ.get("JAX_COMPILATION_CACHE_DIR", str(Path(store.root) / ".xla_cache"))
        return self.task.remote(store, cell, cache)

    def wait(self, refs: list):
        """(a finished ref, its record or None) as soon as one task is done."""
        done, _ = self.ray.wait(refs, num_returns=1)
        return done[0], self.ray.get(done[0])

    def close(self) -> None:
        self.ray.shutdown()


def _jax_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k.startswith(("JAX_", "XLA_"))}
