"""Baselines: the reference controller and the uniform random policy on the default scenario.

Runs --episodes full episodes per policy and team size (fixed seed), prints a table and writes
JSON with the per-configuration summary (`jaxuav.evaluation.summary`: means with Student-t 95%
intervals, rates as counts with exact intervals). "wall s" is the whole evaluation of one row,
compile included.

    python benchmarks/baselines.py [--episodes 1000] [--uavs 2 4 8] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import jax

from jaxuav.baselines import random_policy, reference_policy
from jaxuav.envs.uav.summary import report
from jaxuav.evaluation import rollout_stats
from jaxuav.evaluation.summary import summarise
from jaxuav.envs.uav import UAVEnv
from common import default_out, write_results  # benchmarks/common.py

POLICIES = {
    "reference": lambda env, params: reference_policy(env, params),
    "random": lambda env, params: random_policy(env.action_size),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--uavs", type=int, nargs="+", default=[2, 4, 8])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=default_out(__file__, "baselines.json"))
    args = ap.parse_args()
    rows = []
    print(f"{'policy':<10} {'N':>2} {'success':>8} {'team':>6} {'crash':>6} "
          f"{'(gnd/obs/uav) n':>17} {'coverage':>8} {'return ± 95% CI':>16} {'length':>6} "
          f"{'wall s':>6}")
    for num_uavs in args.uavs:
        env = UAVEnv(num_uavs=num_uavs)
        params = env.default_params
        for name, make in POLICIES.items():
            t0 = time.perf_counter()
            stats = rollout_stats(env, make(env, params), jax.random.key(args.seed),
                                  args.episodes, params)
            seconds = time.perf_counter() - t0
            r = {"policy": name, "num_uavs": num_uavs, "episodes": args.episodes,
                 "seed": args.seed, **summarise(stats, env, params, report), "wall_s": seconds}
            rows.append(r)
            causes = "/".join(str(r[f"crash_rate_{c}"]["events"])
                              for c in ("ground", "obstacle", "uav"))
            ret = r["return"]
            print(f"{name:<10} {num_uavs:>2} {r['success_rate']['mean']:>8.3f} "
                  f"{r['team_success_rate']['mean']:>6.3f} {r['crash_rate']['mean']:>6.3f} "
                  f"{causes:>17} {r['coverage']['mean']:>8.3f} {ret['mean']:>8.3f} ± "
                  f"{(ret['ci95'][1] - ret['ci95'][0]) / 2:.3f} "
                  f"{r['episode_length']['mean']:>6.1f} {seconds:>6.1f}", flush=True)
    write_results(args.out, {"results": rows})


if __name__ == "__main__":
    main()
