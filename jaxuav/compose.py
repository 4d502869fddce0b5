"""`jaxuav compose MEMBER ... --where COMPONENT=WEIGHT ... --out FILE`: weight-conditioned
policies trained apart, saved as one policy file in which each region of ω flies with its
own member (`jaxuav.policy.compose.compose_by_regions`).

    jaxuav compose runs/hover runs/full runs/edge --where safety=0.95 --where coverage=0.175 \\
        --out one.msgpack
    jaxuav evaluate one.msgpack --weights-grid 5

Member k flies the ω whose k-th `--where` component weighs at least its weight (the first
that holds), the last member the rest: K members need K - 1 `--where`. Members are run
directories or saved policy files (`--seed-index` picks the seed of runs of several). The file
is an ordinary policy: evaluate, export and the notebooks read it.
"""

from __future__ import annotations

import argparse
import sys

from jaxuav.commands import non_negative_int
from jaxuav.config import ConfigError
from jaxuav.policy import Policy, PolicyLoadError, compose_by_regions


def _region(text: str) -> tuple[str, float]:
    name, sep, least = text.partition("=")
    try:
        if sep and name:
            return name, float(least)
    except ValueError:
        pass
    raise argparse.ArgumentTypeError(f"{text!r} is not COMPONENT=WEIGHT (e.g. coverage=0.175)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="jaxuav compose", description=__doc__.split("\n")[0])
    ap.add_argument("members", nargs="+", help="run directories or policy files, in order")
    ap.add_argument("--where", type=_region, action="append", default=[], required=True,
                    help="COMPONENT=WEIGHT: the region of the member of the same place")
    ap.add_argument("--temperature", type=float, default=0.005,
                    help="the gate's width at a region's edge (default 0.005)")
    ap.add_argument("--seed-index", type=non_negative_int, default=0,
                    help="which trained seed of num_seeds > 1 runs (every member)")
    ap.add_argument("--out", required=True, help="the policy file to write")
    args = ap.parse_args(argv)
    try:
        members = [Policy.open(m, args.seed_index) for m in args.members]
        compose_by_regions(members, args.where, args.temperature).save(args.out)
    except (ConfigError, PolicyLoadError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    regions = [f"{m} where {c} >= {w}" for m, (c, w) in zip(args.members, args.where)]
    print(f"wrote {args.out}: {'; '.join(regions)}; {args.members[-1]} elsewhere")
    return 0


if __name__ == "__main__":
    sys.exit(main())
