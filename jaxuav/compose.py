"""`jaxuav compose LOW HIGH --split COMPONENT --at W --out FILE`: two weight-conditioned
policies trained apart, saved as one policy file that flies LOW where ω's COMPONENT weight is
below W and HIGH above (`jaxuav.policy.compose.split_by_weight`).

    jaxuav compose runs/edge runs/full --split coverage --at 0.175 --out both.msgpack
    jaxuav evaluate both.msgpack --weights-grid 5

LOW and HIGH are run directories or saved policy files (`--seed-index` picks the seed of a
run of several). The file is an ordinary policy: evaluate, export and the notebooks read it.
"""

from __future__ import annotations

import argparse
import sys

from jaxuav.commands import non_negative_int
from jaxuav.config import ConfigError
from jaxuav.policy import Policy, PolicyLoadError, split_by_weight


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="jaxuav compose", description=__doc__.split("\n")[0])
    ap.add_argument("low", help="the policy for ω below the split (run directory or file)")
    ap.add_argument("high", help="the policy for ω above the split")
    ap.add_argument("--split", required=True, help="the reward component whose weight splits")
    ap.add_argument("--at", required=True, type=float, help="the weight where it splits")
    ap.add_argument("--temperature", type=float, default=0.005,
                    help="the gate's width around the split (default 0.005)")
    ap.add_argument("--seed-index", type=non_negative_int, default=0,
                    help="which trained seed of a num_seeds > 1 run (both members)")
    ap.add_argument("--out", required=True, help="the policy file to write")
    args = ap.parse_args(argv)
    try:
        low, high = (Policy.open(p, args.seed_index) for p in (args.low, args.high))
        both = split_by_weight(low, high, args.split, args.at, args.temperature)
        both.save(args.out)
    except (ConfigError, PolicyLoadError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: {args.low} where {args.split} < {args.at}, {args.high} above")
    return 0


if __name__ == "__main__":
    sys.exit(main())
