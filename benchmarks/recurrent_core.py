"""The recurrent core's forward and backward pass: hand-written backward against autodiff.

`jaxuav.networks.recurrent.scan_cells` (the sequence loop training differentiates, with its
hand-written backward pass) against autodiff of the same loop (`_scan_forward`), on the
shapes training uses: T steps x B sequences of hidden size H (the actor's rows are sequences x
UAVs per minibatch, the critic's one per env). Each case is a jitted gradient of a sum over the
outputs and the final state with respect to W_h, the input projection and the initial state;
best of --repeats, the two alternating, and the largest relative difference of the gradients.

    python benchmarks/recurrent_core.py [--repeats 20]
"""

from __future__ import annotations

import argparse
import functools
import time

import jax
import jax.numpy as jnp

from jaxuav.networks.recurrent import GATES, _scan_forward, initial_hidden, scan_cells
from common import default_out, write_results  # benchmarks/common.py

# (cell, T, B, H, what): the default config's minibatch (10-step chunks, 80 sequences x 4 UAVs
# for the actor, 80 for the critic) and JaxMARL's sizes (GRU 128, 12 actor rows, 4 critic rows)
# with whole 128-step rollouts and with 16-step chunks.
CASES = [("lstm", 10, 320, 64, "default, actor"), ("lstm", 10, 80, 64, "default, critic"),
         ("gru", 128, 12, 128, "JaxMARL sizes, whole rollout, actor"),
         ("gru", 128, 4, 128, "JaxMARL sizes, whole rollout, critic"),
         ("gru", 16, 96, 128, "JaxMARL sizes, 16-step chunks, actor"),
         ("gru", 16, 32, 128, "JaxMARL sizes, 16-step chunks, critic")]


def measure(cell: str, steps: int, batch: int, size: int, repeats: int) -> dict:
    keys = jax.random.split(jax.random.key(0), 5)
    w_h = jax.random.normal(keys[0], (size, GATES[cell] * size)) / size ** 0.5
    x_proj = jax.random.normal(keys[1], (steps, batch, GATES[cell] * size))
    resets = jax.random.uniform(keys[2], (steps, batch)) < 0.02
    hidden = tuple(0.5 * jax.random.normal(k, (batch, size))
                   for k in keys[3:3 + len(initial_hidden(cell, batch, size))])

    def loss(run, w_h, x_proj, hidden):
        outputs, final = run(w_h, x_proj, hidden)
        return jnp.sum(outputs ** 2) + sum(jnp.sum(f) for f in final)

    runs = {"autodiff": lambda w, x, h: _scan_forward(cell, w, x, resets, h)[0],
            "hand-written": lambda w, x, h: scan_cells(cell, w, x, resets, h)}
    grads = {k: jax.jit(jax.grad(functools.partial(loss, f), argnums=(0, 1, 2)))
             for k, f in runs.items()}
    out = {k: g(w_h, x_proj, hidden) for k, g in grads.items()}  # compile and warm up
    error = max(float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(a))) for a, b in zip(
        jax.tree.leaves(out["autodiff"]), jax.tree.leaves(out["hand-written"])))
    best = {k: float("inf") for k in grads}
    for _ in range(repeats):
        for k, g in grads.items():
            t0 = time.perf_counter()
            jax.block_until_ready(g(w_h, x_proj, hidden))
            best[k] = min(best[k], time.perf_counter() - t0)
    return {"cell": cell, "steps": steps, "batch": batch, "size": size,
            "autodiff_ms": 1e3 * best["autodiff"], "hand_written_ms": 1e3 * best["hand-written"],
            "speedup": best["autodiff"] / best["hand-written"], "max_rel_diff": error}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--out", default=default_out(__file__, "recurrent_core.json"))
    args = ap.parse_args()
    print(f"{'cell':>4} {'T':>4} {'B':>4} {'H':>4} {'autodiff ms':>11} {'hand ms':>8} "
          f"{'speedup':>7} {'max rel diff':>12}  case")
    rows = []
    for cell, steps, batch, size, what in CASES:
        r = dict(measure(cell, steps, batch, size, args.repeats), case=what)
        rows.append(r)
        print(f"{cell:>4} {steps:>4} {batch:>4} {size:>4} {r['autodiff_ms']:>11.2f} "
              f"{r['hand_written_ms']:>8.2f} {r['speedup']:>6.2f}x {r['max_rel_diff']:>12.1e}  "
              f"{what}", flush=True)
    write_results(args.out, {"repeats": args.repeats, "results": rows})


if __name__ == "__main__":
    main()
