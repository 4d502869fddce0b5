"""Re-check committed experiment cells on the installed JAX (after a release change, say).

Flies each named training cell's committed final policy on its own evaluation scenarios (the
same episodes and evaluation seed as its record), and with --retrain trains the first named
cell again from its spec in a temporary folder and evaluates it. Prints the committed and the
new figures side by side and writes both to JSON. A flown policy should match its record to
float rounding; a retrained one follows a new trajectory (training amplifies rounding), so
judge it against the spread of the cell's committed seeds.

    python benchmarks/recheck_cells.py base-s0 'env.scenario=UAV-reduced-sensing-v0,rnn=none-s3' \
        --retrain --out benchmarks/results/jax-0.10.1/cells_spot_check.json
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from jaxuav.experiments.cells import POLICY_FILE, _train_and_evaluate, fly_policy
from jaxuav.experiments.grid import CELL_FILE
from jaxuav.policy import Policy
from common import default_out, write_results  # benchmarks/common.py

CELLS = Path(os.path.dirname(os.path.abspath(__file__))) / "results" / "experiments" / "cells"
KEYS = ("return", "success_rate", "crash_rate", "coverage", "episode_length")


def figures(evaluation: dict) -> dict:
    """{key: (mean, [low, high])} of an evaluation summary, for KEYS."""
    return {k: (evaluation[k]["mean"], evaluation[k]["ci95"]) for k in KEYS}


def show(name: str, how: str, committed: dict, now: dict) -> None:
    for k in KEYS:
        (a, (alo, ahi)), (b, (blo, bhi)) = committed[k], now[k]
        print(f"{name[:44]:<44} {how:<9} {k:<15} {a:>9.4f} [{alo:.4f}, {ahi:.4f}]  "
              f"{b:>9.4f} [{blo:.4f}, {bhi:.4f}]", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cells", nargs="+", help="training cells, by folder name")
    ap.add_argument("--retrain", action="store_true", help="train the first cell again")
    ap.add_argument("--cells-dir", default=str(CELLS))
    ap.add_argument("--out", default=default_out(__file__, "cells_spot_check.json"))
    args = ap.parse_args()
    print(f"{'cell':<44} {'how':<9} {'figure':<15} {'committed':>27}  {'now':>27}")
    out = {"flown": {}, "retrained": {}}
    records = {n: json.loads((Path(args.cells_dir) / n / CELL_FILE).read_text())
               for n in args.cells}
    for name, record in records.items():
        spec = record["spec"]
        policy = Policy.from_file(Path(args.cells_dir) / name / POLICY_FILE)
        now = fly_policy(policy, None, spec["episodes"], spec["eval_seed"], shielded=False)
        out["flown"][name] = {"committed": figures(record["result"]["eval"]),
                              "now": figures(now), "committed_jax": record.get("jax")}
        show(name, "flown", out["flown"][name]["committed"], out["flown"][name]["now"])
    if args.retrain:
        name, record = next(iter(records.items()))
        start = time.perf_counter()
        with tempfile.TemporaryDirectory() as scratch:
            result = _train_and_evaluate(record["spec"], Path(scratch))
        out["retrained"][name] = {"committed": figures(record["result"]["eval"]),
                                  "now": figures(result["eval"]),
                                  "committed_jax": record.get("jax"),
                                  "wall_s": time.perf_counter() - start}
        show(name, "retrained", out["retrained"][name]["committed"],
             out["retrained"][name]["now"])
    write_results(args.out, out)


if __name__ == "__main__":
    main()
