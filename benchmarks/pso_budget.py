"""The particle swarm given a fair fight: its quality against its planning time, at several
budgets, with and without the safety filter, on the policy's own scenarios.

For each PSO budget (particles x iterations; the rest of `PSOConfig` at its defaults) and for
the learned policy: return, UAVs at target and crashed (counts of UAV flights, exact 95%
intervals) over --episodes evaluation scenarios (seed --seed, the policy's held-out ones), and
the planning time per decision on this CPU: one PSO plan's median (timed alone after a
warm-up) divided by the env steps it covers (replan_every), against one `Policy.act` for the
team. The policy through the filter is the reference every row is paired with, scenario by
scenario: the return's paired difference (Student-t 95%) and the crashes' exact sign test.
The default budget is 24 x 4; the search has knots x N x 3 dimensions (24 at 4 UAVs).

Timings depend on what else runs on the machine: run this alone.

    python benchmarks/pso_budget.py [--episodes 200] [--budgets 6x1 12x2 24x4 48x4 96x8]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxuav import registry
from jaxuav.baselines.pso import PSOConfig, plan
from jaxuav.policy import Policy
from jaxuav.evaluation import rollout_stats
from jaxuav.evaluation.summary import summarise
from jaxuav.experiments.cells import planner_stats
from jaxuav.experiments.planning_speed import time_calls
from jaxuav.stats import counts_of, paired, paired_counts
from common import default_out, write_results  # benchmarks/common.py

POLICY = "benchmarks/results/experiments/cells/base-s0"  # default config, seed 0, 1M steps


def budget(text: str) -> tuple[int, int]:
    particles, iterations = (int(x) for x in text.lower().split("x"))
    return particles, iterations


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", default=POLICY, help="run dir or policy file")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--budgets", nargs="+", type=budget,
                    default=[(6, 1), (12, 2), (24, 4), (48, 4), (96, 8)],
                    help="PSO budgets, particles x iterations, e.g. 24x4")
    ap.add_argument("--calls", type=int, default=30, help="timed calls per latency")
    ap.add_argument("--out", default=default_out(__file__, "pso_budget.json"))
    args = ap.parse_args()
    policy = Policy.open(args.policy)
    config = policy.config
    env, params = registry.make_from(config.env)
    key = jax.random.key(args.seed)
    spec = registry.spec(config.env.id)
    n = env.num_agents
    rows, returns, crashes = {}, {}, {}

    def record(name, stats, flown, latency_us, per_decision_us, extra=None):
        rows[name] = {**summarise(stats, flown, params, spec.report),
                      "plan_latency_us": latency_us, "per_decision_us": per_decision_us,
                      **(extra or {})}
        returns[name] = np.asarray(stats["return"])
        crashes[name] = counts_of(stats["crashes"], n)

    obs, state = jax.jit(env.reset)(key, params)
    hidden, starts = policy.init_hidden(n), jnp.ones(n, bool)
    for shielded in (False, True):
        act = time_calls(lambda s=shielded: policy.act(obs, hidden, starts, shielded=s),
                         args.calls * 10)
        flown = policy.shielded_env(env) if shielded else env
        t0 = time.perf_counter()
        stats = rollout_stats(flown, policy.rollout_fn(True), key, args.episodes, params,
                              init_carry=hidden)
        record("policy + filter" if shielded else "policy", stats, flown, act,
               act["median_us"], {"eval_s": time.perf_counter() - t0})
        print(f"policy shielded={shielded}: {time.perf_counter() - t0:.0f} s", flush=True)
    for particles, iterations in args.budgets:
        pso = PSOConfig(num_particles=particles, iterations=iterations)
        keys = iter(jax.random.split(jax.random.key(1), args.calls + 64))
        latency = time_calls(lambda: plan(env, params, state, next(keys), pso)[0], args.calls)
        per_decision = latency["median_us"] / pso.replan_every
        model_steps = particles * (iterations + 1) * pso.horizon / pso.replan_every
        for shielded in (False, True):
            t0 = time.perf_counter()
            stats, flown, _ = planner_stats("pso", config, args.episodes, args.seed, shielded,
                                            pso)
            name = f"PSO {particles}x{iterations}" + (" + filter" if shielded else "")
            record(name, stats, flown, latency, per_decision,
                   {"particles": particles, "iterations": iterations,
                    "model_steps_per_env_step": model_steps,
                    "eval_s": time.perf_counter() - t0})
            print(f"{name}: {time.perf_counter() - t0:.0f} s", flush=True)
    for name, r in rows.items():
        r["return_minus_policy_filter"] = paired(returns[name], returns["policy + filter"])
        r["crashes_vs_policy_filter"] = paired_counts(crashes[name], crashes["policy + filter"])
    print(format_table(rows))
    write_results(args.out, {"policy": args.policy, "episodes": args.episodes,
                             "seed": args.seed, "num_uavs": n,
                             "search_dimensions": PSOConfig().knots * n * env.action_size,
                             "rows": rows})


def format_table(rows: dict) -> str:
    lines = [f"{'planner':<22} {'model steps':>11} {'per decision us':>15} {'at target':>9} "
             f"{'crashed [95%]':>27} {'return':>16} {'minus policy+filter':>20} {'crash p':>8}"]
    for name, r in rows.items():
        c, ret, d = r["crash_rate"], r["return"], r["return_minus_policy_filter"]
        steps = r.get("model_steps_per_env_step")
        lines.append(
            f"{name:<22} {'' if steps is None else f'{steps:.0f}':>11} "
            f"{r['per_decision_us']:>15.0f} {r['success_rate']['mean']:>9.2%} "
            f"{c['events']:>4} {c['mean']:>6.2%} [{c['ci95'][0]:.2%}, {c['ci95'][1]:.2%}] "
            f"{ret['mean']:>+8.3f} ± {(ret['ci95'][1] - ret['ci95'][0]) / 2:.3f} "
            f"{d['mean']:>+11.3f} ± {(d['ci95'][1] - d['ci95'][0]) / 2:.3f} "
            f"{r['crashes_vs_policy_filter']['p']:>8.3f}")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
