"""Run by test_jax_release.py: does the installed JAX compile jaxuav-shaped programs right once
the batch is large? Each check computes the same numbers two ways: one at a batch above the
size where jax/jaxlib 0.10.2 breaks (32,769 rows of float32, upstream jax issue 39103), one
eagerly, in pieces or split over devices below it. It records the largest difference and the
seconds taken. The process must see 8 devices (forced host devices on a CPU). Writes
OUT/found.json.

    XLA_FLAGS=--xla_force_host_platform_device_count=8 python tests/release_guard.py OUT
"""

import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxuav.config import load
from jaxuav.devices import Layout
from jaxuav.env import AutoResetWrapper
from jaxuav.mappo.trainer import Trainer
from jaxuav.registry import make

ROWS = 32_769  # the reproducer's smallest failing float32 size on 0.10.2
NUM_ENVS, NUM_UAVS, SPLIT = 8_200, 4, 8  # 32,800 UAV rows; 8 pieces of 1,025 envs (4,100 rows)
# One update, as small as an update can be but for the batch: its actor runs on 32,800 rows
# per step in the rollout and in the one minibatch.
UPDATE = [f"num_envs={NUM_ENVS}", f"env.num_uavs={NUM_UAVS}", "num_steps=2", "chunk_length=2",
          "update_epochs=1", "num_minibatches=1", f"total_timesteps={2 * NUM_ENVS}",
          "fc_size=32", "rnn_size=16"]


def gaps(a, b) -> dict:
    """Largest |a - b| over float leaves (relative to max(1, |b|)) and the number of unequal
    entries over integer and boolean leaves, for two pytrees of the same structure."""
    worst_float, unequal = 0.0, 0
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        x, y = np.asarray(x), np.asarray(y)
        if x.dtype.kind == "f":
            rel = np.abs(x - y) / np.maximum(1.0, np.abs(y))
            worst_float = max(worst_float, float(np.nanmax(rel)) if rel.size else 0.0)
            unequal += int(np.sum(np.isnan(x) != np.isnan(y)))
        else:
            unequal += int(np.sum(x != y))
    return {"float": worst_float, "unequal": unequal}


def reproducer() -> dict:
    """Upstream's pattern: per row, sum((M @ row) ** 2), vmapped; eager against jit."""
    i = jnp.arange(ROWS, dtype=jnp.float32)
    x = jnp.stack((i, jnp.zeros_like(i), jnp.zeros_like(i)), axis=1)
    matrix = jnp.eye(3, dtype=jnp.float32)

    def f(x):
        return jax.vmap(lambda row: jnp.sum((matrix @ row) ** 2))(x)

    eager, jitted = f(x), jax.jit(f)(x)
    return {**gaps(jitted, eager), "rows": ROWS, "last_eager": float(eager[-1]),
            "last_jit": float(jitted[-1])}


def env_step() -> dict:
    """One auto-resetting step of 8,200 envs x 4 UAVs in one call against the same envs
    stepped in 8 calls of 1,025 (every per-env key, state and action the same)."""
    env, params = make("UAV-v0", num_uavs=NUM_UAVS)
    env = AutoResetWrapper(env)
    keys = jax.random.split(jax.random.key(0), NUM_ENVS)
    _, state = jax.jit(jax.vmap(env.reset, (0, None)))(keys, params)
    action = jax.random.uniform(jax.random.key(1), (NUM_ENVS, NUM_UAVS, 3), minval=-1.0,
                                maxval=1.0)
    step = jax.jit(lambda k, s, a: env.step_envs(k, s, a, params))
    for _ in range(3):  # a few steps in: UAVs moving, some neighbours and obstacles in view
        _, state, *_ = step(keys, state, action)
    whole = step(keys, state, action)
    piece = NUM_ENVS // SPLIT
    parts = [step(*jax.tree.map(lambda x: x[j * piece:(j + 1) * piece], (keys, state, action)))
             for j in range(SPLIT)]
    pieces = jax.tree.map(lambda *xs: jnp.concatenate(xs), *parts)
    return {**gaps(whole, pieces), "rows": NUM_ENVS * NUM_UAVS}


def training_update() -> dict:
    """One rollout-and-PPO update of 8,200 envs x 4 UAVs on one device against the same update
    laid over 8 devices (`jaxuav.devices.Layout`: each device steps 1,025 envs, 4,100 rows)."""
    trainer = Trainer(load(None, UPDATE))
    state = jax.jit(trainer.init)(jax.random.key(0))
    whole = jax.jit(trainer.update)(state)
    layout = Layout(SPLIT)
    shardings = layout.shardings(state, env_axis=0)
    split = jax.jit(trainer.update, in_shardings=(shardings,),
                    out_shardings=(shardings, layout.replicated))(layout.place(state, 0))
    return {**gaps(whole, split), "rows": NUM_ENVS * NUM_UAVS}


if __name__ == "__main__":
    out = Path(sys.argv[1])
    found = {"jax": jax.__version__}
    for check in (reproducer, env_step, training_update):
        start = time.perf_counter()
        found[check.__name__] = {**check(), "seconds": time.perf_counter() - start}
    (out / "found.json").write_text(json.dumps(found, indent=2))
