"""Selection apart from reporting: does rnn-placement's choice of the LSTM placement (the one
GRU is then tried at) survive when it is made on scenarios disjoint from the reporting ones?

rnn-placement picks the LSTM placement with the highest mean return over its 5 seeds on the
evaluation scenarios of key 1000, the same scenarios its tables report. Here every LSTM cell's
committed policy flies --episodes scenarios of a selection key (default 2000, disjoint from
1000 and from training), and the placement is chosen again on those alone.

    python benchmarks/selection.py [--episodes 500] [--key 2000]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from jaxuav.experiments import report as rp
from jaxuav.experiments.cells import fly_policy, frozen_policy
from jaxuav.experiments.rnn import MIN_SEEDS, PLACEMENTS, SENSING
from common import default_out, write_results  # benchmarks/common.py

CELLS = Path("benchmarks/results/experiments/cells")
REPORT = Path("docs/experiments/rnn-placement/results.json")


def cell_name(sensing: str, placement: str, seed: int) -> str:
    """The committed cell of an LSTM placement (names list the keys that differ from base)."""
    keys = ([] if sensing == "default" else ["env.scenario=UAV-reduced-sensing-v0"]) + (
        [] if placement == "both" else [f"rnn={placement}"])
    return f"{','.join(keys) or 'base'}-s{seed}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--key", type=int, default=2000, help="the selection key (not 1000)")
    ap.add_argument("--out", default=default_out(__file__, "selection.json"))
    args = ap.parse_args()
    if args.key == 1000:
        raise SystemExit("--key: 1000 is the reporting key; choose another")
    reported = json.loads(REPORT.read_text())["best_lstm_placement"]
    out = {}
    for sensing in SENSING:
        means = {}
        for placement in PLACEMENTS:
            returns = []
            for seed in range(MIN_SEEDS):
                policy = frozen_policy(CELLS / cell_name(sensing, placement, seed))
                summary = fly_policy(policy, None, args.episodes, args.key, False)
                returns.append(rp.score(summary, "return"))
            means[placement] = {"per_seed": returns, "mean": float(np.mean(returns))}
            print(f"{sensing:8s} {placement:7s} {means[placement]['mean']:+.4f} "
                  f"{' '.join(f'{r:+.3f}' for r in returns)}", flush=True)
        chosen = max((p for p in PLACEMENTS if p != "none"), key=lambda p: means[p]["mean"])
        out[sensing] = {"returns": means, "chosen_on_selection_key": chosen,
                        "chosen_on_reporting_key": reported[sensing],
                        "same": chosen == reported[sensing]}
        print(f"{sensing}: chosen on key {args.key}: {chosen}; on the reporting key 1000: "
              f"{reported[sensing]}", flush=True)
    write_results(args.out, {"episodes": args.episodes, "selection_key": args.key,
                             "reporting_key": 1000, "sensing": out})


if __name__ == "__main__":
    main()
