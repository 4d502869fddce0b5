"""The safety filter side by side: learned policies and the reference controller, with and
without the filter, on the default scenario and on harder ones, on enough flights that a crash
rate can be told from the reference controller's.

Rows: the default policy (mean action) without and with the filter; a policy trained with the
filter in the loop (shield=train), flown with and without it; the reference controller without
and with the same filter. Scenes: UAV-v0 (what the policies trained on), UAV-dense-v0 (16
obstacles), UAV-windy-v0 (gusts of 1 m/s^2 and a cross-wind), UAV-8-v0 (8 UAVs, twice the
trained number). Every row of a scene flies the same --episodes scenarios (evaluation seed
--seed, disjoint from the training keys): 10,000 episodes are 40,000 UAV flights at 4 UAVs.

Statistics (`jaxuav.stats`): crashes as counts of UAV flights with exact (Clopper-Pearson) 95%
intervals; against the unfiltered reference controller on the same scenarios, the return's
paired difference and the crashes' exact sign test over the episodes where the two crashed a
different number of UAVs. "fewer" / "more": the one-sided test gives p < 0.05 after Holm's
adjustment over the scenes of that row; "not shown" otherwise.

    python benchmarks/safety.py      # the committed policies (see --policy, --trained-with-filter)
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from jaxuav import registry
from jaxuav.baselines import reference_policy
from jaxuav.envs.uav.safety import Shielded, shield_rates
from jaxuav.evaluation import rollout_stats
from jaxuav.evaluation.summary import summarise
from jaxuav.policy import Policy
from jaxuav.registry import make
from jaxuav.stats import counts_of, holm, paired, paired_counts
from common import default_out, write_results  # benchmarks/common.py

SCENES = ("UAV-v0", "UAV-dense-v0", "UAV-windy-v0", "UAV-8-v0")
POLICY = "benchmarks/results/experiments/cells/base-s0"  # default config, seed 0, 1M steps
TRAINED_WITH_FILTER = "benchmarks/results/safety/shield-train-s0.msgpack"  # shield=train, same
ALPHA = 0.05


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


def fly_scene(scene: str, run: Policy, trained: Policy | None, episodes: int, seed: int
              ) -> dict:
    """Every row on one scene's scenarios: {row: summary with its paired comparisons}."""
    env, params = make(scene)
    key = jax.random.key(seed)
    results, returns, crashes = {}, {}, {}
    for name, (fn, carry, flown) in rows_for(run, trained, env, params).items():
        t0 = time.perf_counter()
        stats = rollout_stats(flown, fn, key, episodes, params, init_carry=carry)
        r = summarise(stats, flown, params, registry.spec(scene).report)
        if isinstance(flown, Shielded):
            r["shield"] = shield_rates(stats)
        r["wall_s"] = time.perf_counter() - t0
        returns[name] = np.asarray(stats["return"])
        crashes[name] = counts_of(stats["crashes"], env.num_agents)
        results[name] = r
    for name, r in results.items():
        r["return_minus_reference"] = paired(returns[name], returns["reference"])
        r["crashes_vs_reference"] = paired_counts(crashes[name], crashes["reference"])
    return results


def add_verdicts(results: dict) -> None:
    """Holm over the scenes of each row, one-sided each way; the verdict of each row/scene."""
    rows = {name for scene in results.values() for name in scene if name != "reference"}
    for name in rows:
        scenes = [s for s in results if name in results[s]]
        tests = [results[s][name]["crashes_vs_reference"] for s in scenes]
        fewer = holm([t["p_a_fewer"] for t in tests])
        more = holm([t["p_a_more"] for t in tests])
        for s, t, pf, pm in zip(scenes, tests, fewer, more):
            t["p_a_fewer_holm"], t["p_a_more_holm"] = pf, pm
            t["verdict"] = "fewer" if pf < ALPHA else "more" if pm < ALPHA else "not shown"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", default=POLICY,
                    help="a policy trained without the filter (run dir or policy file)")
    ap.add_argument("--trained-with-filter", default=TRAINED_WITH_FILTER,
                    help="a policy trained with shield=train (run dir or policy file; "
                         "'' to leave its rows out)")
    ap.add_argument("--episodes", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--scenes", nargs="+", default=list(SCENES))
    ap.add_argument("--out", default=default_out(__file__, "safety.json"))
    args = ap.parse_args()
    run = Policy.open(args.policy)
    trained = Policy.open(args.trained_with_filter) if args.trained_with_filter else None
    results = {scene: fly_scene(scene, run, trained, args.episodes, args.seed)
               for scene in args.scenes}
    add_verdicts(results)
    print(format_table(results))
    write_results(args.out, {"policy": args.policy,
                             "trained_with_filter": args.trained_with_filter,
                             "episodes": args.episodes, "seed": args.seed,
                             "alpha": ALPHA, "results": results})


def format_table(results: dict) -> str:
    lines = [f"{'scene':<13} {'policy':<35} {'at target':>9} {'UAV flights':>11} "
             f"{'crashed':>27} {'gnd/obs/uav':>13} {'vs reference':>12} "
             f"{'return':>15} {'minus ref':>15} {'filtered':>8}"]
    for scene, rows in results.items():
        for name, r in rows.items():
            c = r["crash_rate"]
            causes = "/".join(str(r[f"crash_rate_{k}"]["events"])
                              for k in ("ground", "obstacle", "uav"))
            crashed = (f"{c['events']:>5} {c['mean']:>6.3%} "
                       f"[{c['ci95'][0]:.3%}, {c['ci95'][1]:.3%}]")
            ret, diff = r["return"], r["return_minus_reference"]
            verdict = r["crashes_vs_reference"].get("verdict", "")
            filtered = f"{r['shield']['intervention_rate']:>8.1%}" if "shield" in r else ""
            lines.append(
                f"{scene:<13} {name:<35} {r['success_rate']['mean']:>9.2%} {c['trials']:>11} "
                f"{crashed:>27} {causes:>13} {verdict:>12} "
                f"{ret['mean']:>+8.3f} ± {(ret['ci95'][1] - ret['ci95'][0]) / 2:.3f} "
                f"{diff['mean']:>+8.3f} ± {(diff['ci95'][1] - diff['ci95'][0]) / 2:.3f} "
                f"{filtered}")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
