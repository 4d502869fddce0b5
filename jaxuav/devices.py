"""Laying a training state over several devices: one program, the envs split between them.

With `devices = N` (or "auto": every local device) the env axis of the training state (the env
states, observations and recurrent states of the rollout) is laid over a 1-D `jax.make_mesh`
mesh, axis "envs", with `NamedSharding`; parameters, optimiser state and keys are replicated.
The compiled rollout-and-update is the same program as on one device, partitioned by XLA
(GSPMD): each device steps its num_envs / N envs; the minibatch shuffle across envs and the
gradient, a mean over every env's transitions, become collectives inside the update, so every
device applies the same averaged gradient to its replica of the parameters. One device (the
default) places nothing and compiles the program it always did.
"""

from __future__ import annotations

import jax
from jax.sharding import NamedSharding, PartitionSpec

from jaxuav.config import Config

AXIS = "envs"


def device_count(config: Config) -> int:
    """The number of devices `config.devices` asks for ("auto": every local device)."""
    return jax.local_device_count() if config.devices == "auto" else int(config.devices)


def problems(config: Config) -> list[str]:
    """What stops `config.devices` from being used here, each naming the key."""
    n, have = device_count(config), jax.local_device_count()
    out = []
    if n > have:
        out.append(f"devices: {n} asked, but this process sees {have} "
                   f"{jax.default_backend()} device(s); use at most {have} or \"auto\"")
    elif config.num_envs % n:
        out.append(f"devices: {n} does not divide num_envs={config.num_envs}; each device "
                   f"steps an equal share of the envs: use a divisor of {config.num_envs}")
    return out


class Layout:
    """Where each leaf of a training state lives on a mesh of `n` devices."""

    def __init__(self, n: int):
        # Auto axes: XLA propagates the env split through the program (the keys split per
        # step, for one, are not laid out by hand).
        self.mesh = jax.make_mesh((n,), (AXIS,), devices=jax.local_devices()[:n],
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
