"""Baselines: the reference controller and the uniform random policy on the default scenario.

Runs --episodes full episodes per policy and team size (fixed seed), prints a table and writes
JSON with the per-configuration summary (means with 95% confidence intervals). "wall s" is the
whole evaluation of one row, compile included.

    python benchmarks/baselines.py [--episodes 1000] [--uavs 2 4 8] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from jaxuav.baselines import random_policy, reference_policy
from jaxuav.evaluation import rollout_stats
from jaxuav.envs.uav import UAVEnv
from common import default_out, write_results  # benchmarks/common.py

POLICIES = {
    "reference": lambda env, params: reference_policy(env, params),
    "random": lambda env, params: random_policy(env.action_size),
}


def mean_ci(x: np.ndarray) -> tuple[float, float]:
    """Mean and half-width of its normal-approximation 95% confidence interval."""
    x = np.asarray(x, np.float64)
    return float(x.mean()), float(1.96 * x.std(ddof=1) / np.sqrt(len(x)))


def summarise(stats: dict[str, np.ndarray], num_uavs: int) -> dict:
    """Per-configuration summary of rollout_stats' per-episode arrays."""
    causes = stats["crash_causes"].sum(0) / (len(stats["return"]) * num_uavs)
    out = {}
    for name, key in [("success_rate", "arrivals"), ("team_success", "success"),
                      ("crash_rate", "crashes"), ("coverage", "coverage"), ("return", "return"),
                      ("length", "length")]:
        out[name], out[name + "_ci95"] = mean_ci(stats[key])
    out["crash_rate_ground"], out["crash_rate_obstacle"], out["crash_rate_uav"] = map(float, causes)
    finite = stats["min_separation"][np.isfinite(stats["min_separation"])]
    out["min_separation_median"] = float(np.median(finite)) if len(finite) else None
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--uavs", type=int, nargs="+", default=[2, 4, 8])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=default_out(__file__, "baselines.json"))
    args = ap.parse_args()
    rows = []
    print(f"{'policy':<10} {'N':>2} {'success':>8} {'team':>6} {'crash':>6} "
          f"{'(gnd/obs/uav)':>17} {'coverage':>8} {'return ± 95% CI':>16} {'length':>6} "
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
                 "seed": args.seed, **summarise(stats, num_uavs), "wall_s": seconds}
            rows.append(r)
            causes = (f"{r['crash_rate_ground']:.3f}/{r['crash_rate_obstacle']:.3f}/"
                      f"{r['crash_rate_uav']:.3f}")
            print(f"{name:<10} {num_uavs:>2} {r['success_rate']:>8.3f} {r['team_success']:>6.3f} "
                  f"{r['crash_rate']:>6.3f} {causes:>17} {r['coverage']:>8.3f} "
                  f"{r['return']:>8.3f} ± {r['return_ci95']:.3f} {r['length']:>6.1f} "
                  f"{seconds:>6.1f}", flush=True)
    write_results(args.out, {"results": rows})


if __name__ == "__main__":
    main()
