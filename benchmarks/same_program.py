"""Fingerprints of the compiled training program: a refactor that leaves them unchanged
changes nothing that runs, so its throughput is the old one by construction.

    python benchmarks/same_program.py [--out FILE]

For each case (the default config, and with shield=train, weights=conditioned, rnn=none), the
SHA-256 of the StableHLO text of `jax.jit(make_train(config))` lowered for one key (no source
locations in it). Run it in two checkouts (PYTHONPATH=OTHER_CHECKOUT for the other one) and
compare the tables.
"""

from __future__ import annotations

import argparse
import hashlib

import jax

from jaxuav.config import load
from jaxuav.mappo.trainer import make_train
from common import default_out, write_results  # benchmarks/common.py

CASES = ([], ["shield=train"], ["weights=conditioned"], ["rnn=none"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=default_out(__file__, "same_program.json"))
    args = ap.parse_args()
    rows = []
    print(f"{'case':<22} {'StableHLO chars':>15}  sha256")
    for case in CASES:
        config = load(None, ["total_timesteps=6400", "num_envs=16", "num_steps=200", *case])
        text = jax.jit(make_train(config)).lower(jax.random.key(0)).as_text()
        row = {"case": " ".join(case) or "default", "chars": len(text),
               "sha256": hashlib.sha256(text.encode()).hexdigest()}
        rows.append(row)
        print(f"{row['case']:<22} {row['chars']:>15,}  {row['sha256'][:16]}", flush=True)
    write_results(args.out, {"results": rows})


if __name__ == "__main__":
    main()
