"""The safety filter side by side: learned policies and the reference controller, with and
without the filter, on the default scenario and on harder ones.

Rows: the default run's policy (mean action) without and with the filter; a run trained with
the filter in the loop (shield=train), flown with and without it; the reference controller
without and with the same filter. Scenes: UAV-v0 (what the policies trained on), UAV-dense-v0
(16 obstacles), UAV-windy-v0 (gusts of 1 m/s^2 and a cross-wind), UAV-8-v0 (8 UAVs, twice the
trained number). Every row of a scene flies the same --episodes scenarios (evaluation seed
--seed, disjoint from the training keys); means with 95% CIs over episodes, and the return
minus the unfiltered reference's, paired by scenario.

    python benchmarks/safety.py --run runs/default --trained-with-filter runs/shield-train
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from jaxuav.baselines import reference_policy
from jaxuav.evaluation.summary import mean_ci, summarise
from jaxuav.evaluation import rollout_stats
from jaxuav.policy import Policy
from jaxuav import registry
from jaxuav.registry import make
from jaxuav.envs.uav.safety import Shielded, shield_rates
from common import default_out, write_results  # benchmarks/common.py

SCENES = ("UAV-v0", "UAV-dense-v0", "UAV-windy-v0", "UAV-8-v0")


def rows_for(run: Policy, trained: Policy | None, env, params) -> dict:
    """{row name: (policy_fn, initial carry, env to fly in)}."""
    shielded = run.shielded_env(env)
    hidden = run.init_hidden(env.num_agents)
    rows = {"policy": (run.rollout_fn(), hidden, env),
            "policy + filter": (run.rollout_fn(), hidden, shielded)}
    if trained is not None:
        rows["trained with filter, flown without"] = (trained.rollout_fn(), hidden, env)
        rows["trained with filter, + filter"] = (
            trained.rollout_fn(), hidden, trained.shielded_env(env))
    reference = reference_policy(env, params)
    rows["reference"] = (reference, None, env)
    rows["reference + filter"] = (reference, None, shielded)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", required=True, help="a run trained without the filter")
    ap.add_argument("--trained-with-filter", help="a run trained with shield=train")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--scenes", nargs="+", default=list(SCENES))
    ap.add_argument("--out", default=default_out(__file__, "safety.json"))
    args = ap.parse_args()
    run = Policy.load(args.run)
    trained = Policy.load(args.trained_with_filter) if args.trained_with_filter else None
    results = {}
    print(f"{'scene':<14} {'policy':<36} {'at target':>9} {'crashed':>8} {'ground':>7} "
          f"{'obstacle':>8} {'uav':>6} {'coverage':>8} {'return':>16} {'vs reference':>16} "
          f"{'to target s':>11} {'filtered':>8}")
    for scene in args.scenes:
        env, params = make(scene)
        key = jax.random.key(args.seed)
        results[scene] = {}
        returns = {}
        for name, (fn, carry, flown) in rows_for(run, trained, env, params).items():
            t0 = time.perf_counter()
            stats = rollout_stats(flown, fn, key, args.episodes, params, init_carry=carry)
            r = summarise(stats, flown, params, registry.spec(scene).report)
            if isinstance(flown, Shielded):
                r["shield"] = shield_rates(stats)
            r["wall_s"] = time.perf_counter() - t0
            returns[name] = np.asarray(stats["return"])
            results[scene][name] = r
        for name, r in results[scene].items():
            r["return_minus_reference"] = mean_ci(returns[name] - returns["reference"])
            diff, ret = r["return_minus_reference"], r["return"]
            ttt = r["time_to_target_s"]["mean"] if r["time_to_target_s"] else float("nan")
            filtered = f"{r['shield']['intervention_rate']:>8.1%}" if "shield" in r else ""
            print(f"{scene:<14} {name:<36} {r['success_rate']['mean']:>9.1%} "
                  f"{r['crash_rate']['mean']:>8.2%} {r['crash_rate_ground']['mean']:>7.2%} "
                  f"{r['crash_rate_obstacle']['mean']:>8.2%} {r['crash_rate_uav']['mean']:>6.2%} "
                  f"{r['coverage']['mean']:>8.1%} {ret['mean']:>+9.3f} ± "
                  f"{(ret['ci95'][1] - ret['ci95'][0]) / 2:.3f} {diff['mean']:>+9.3f} ± "
                  f"{(diff['ci95'][1] - diff['ci95'][0]) / 2:.3f} {ttt:>11.1f} {filtered}",
                  flush=True)
    write_results(args.out, {"run": args.run, "trained_with_filter": args.trained_with_filter,
                             "episodes": args.episodes, "seed": args.seed,
                             "results": results})


if __name__ == "__main__":
    main()
