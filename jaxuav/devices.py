"""Laying a training state over several devices: one program, the envs split between them.

With `devices = N` (or "auto": every device, of every process) the env axis of the training state (the env
states, observations and recurrent states of the rollout) is laid over a 1-D `jax.make_mesh`
mesh, axis "envs", with `NamedSharding`; parameters, optimiser state and keys are replicated.
The compiled rollout-and-update is the same program as on one device, partitioned by XLA
(GSPMD): each device steps its num_envs / N envs; the minibatch shuffle across envs and the
gradient, a mean over every env's transitions, become collectives inside the update, so every
device applies the same averaged gradient to its replica of the parameters. One device (the
default) places nothing and compiles the program it always did.

Several hosts (`python -m jaxuav.train --distributed`): every process runs the same program
over one mesh of every process's devices (`initialize` joins them through
`jax.distributed.initialize`); each process steps the envs on its own devices, and only process
0 writes the run directory's files (orbax writes each process's shards of a checkpoint and has
process 0 write its metadata).
"""

from __future__ import annotations

import socket
import time

import jax
from jax.sharding import NamedSharding, PartitionSpec

from jaxuav.config import Config, ConfigError

AXIS = "envs"


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, timeout_s: int = 120) -> None:
    """Join this process to a multi-process run (before any JAX computation).

    Arguments left None are read from the cluster's environment as JAX detects it (SLURM,
    Open MPI, a TPU pod, or JAX_COORDINATOR_ADDRESS and the like). A process other than 0
    first waits at most `timeout_s` for the coordinator to listen, and raises ConfigError
    naming the flag if it never does: JAX's own failure to connect ends the process without
    a Python error."""
    if coordinator and process_id not in (None, 0):
        wait_for(coordinator, timeout_s, "--coordinator",
                 f"process {process_id} of {num_processes}",
                 "start process 0 there, or check the address and that the port is reachable "
                 "(--coordinator-timeout sets the wait)")
    try:
        jax.distributed.initialize(coordinator_address=coordinator,
                                   num_processes=num_processes, process_id=process_id,
                                   initialization_timeout=timeout_s)
    except (RuntimeError, ValueError) as err:
        raise ConfigError([f"--distributed: could not join the run ({type(err).__name__}: "
                           f"{str(err).splitlines()[0]}); give --coordinator, "
                           f"--num-processes and --process-id, or run under a cluster "
                           f"manager JAX detects"]) from err


def wait_for(address: str, timeout_s: float, flag: str, who: str, hint: str) -> None:
    """Return once something listens at HOST:PORT; after timeout_s, ConfigError naming
    `flag`: "<flag>: <who> found nothing at <address> within <timeout_s> s: <hint>"."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError([f"{flag}: expected HOST:PORT, got {address!r}"])
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            socket.create_connection((host, int(port)), timeout=1.0).close()
            return
        except OSError as err:
            if time.monotonic() >= deadline:
                raise ConfigError([f"{flag}: {who} found nothing at {address} within "
                                   f"{timeout_s:g} s: {hint} ({err})"]) from None
            time.sleep(0.5)


def is_primary() -> bool:
    """Whether this process writes the run's files (process 0 of a multi-process run)."""
    return jax.process_index() == 0


def device_count(config: Config) -> int:
    """The number of devices `config.devices` asks for ("auto": every device of every
    process)."""
    return jax.device_count() if config.devices == "auto" else int(config.devices)


def problems(config: Config) -> list[str]:
    """What stops `config.devices` from being used here, each naming the key."""
    n, have, processes = device_count(config), jax.device_count(), jax.process_count()
    out = []
    if n > have:
        out.append(f"devices: {n} asked, but this process sees {have} "
                   f"{jax.default_backend()} device(s); use at most {have} or \"auto\"")
    elif processes > 1 and n != have:
        out.append(f"devices: {n} asked, but a run of {processes} processes uses all of their "
                   f"{have} devices; use \"auto\" or {have}")
    elif config.num_envs % n:
        out.append(f"devices: {n} does not divide num_envs={config.num_envs}; each device "
                   f"steps an equal share of the envs: use a divisor of {config.num_envs}")
    return out


class Layout:
    """Where each leaf of a training state lives on a mesh of `n` devices."""

    def __init__(self, n: int):
        # Auto axes: XLA propagates the env split through the program (the keys split per
        # step, for one, are not laid out by hand).
        self.mesh = jax.make_mesh((n,), (AXIS,), devices=jax.devices()[:n],
                                  axis_types=(jax.sharding.AxisType.Auto,))
        self.replicated = NamedSharding(self.mesh, PartitionSpec())

    @classmethod
    def of(cls, config: Config) -> "Layout | None":
        """The layout of `config`, or None on one device (nothing is placed)."""
        n = device_count(config)
        return cls(n) if n > 1 else None

    def shardings(self, state, env_axis: int):
        """Shardings like `state` (a RunnerState): its env carry split over the devices at
        `env_axis` (1 when the state has a leading seed axis, else 0), the rest replicated."""
        def split(x):
            spec = [None] * x.ndim
            spec[env_axis] = AXIS
            return NamedSharding(self.mesh, PartitionSpec(*spec))

        return jax.tree.map(lambda _: self.replicated, state).replace(
            env=jax.tree.map(split, state.env))

    def place(self, state, env_axis: int):
        """`state` moved onto its shardings."""
        return jax.device_put(state, self.shardings(state, env_axis))
