"""planning-speed: how long the trained policy and the particle-swarm planner take to decide,
at 2, 4, 6 and 8 UAVs, with their quality side by side.

Per team size N: the CTDE policy of ctde-vs-independent (seed 0) and the PSO planner.
  decision latency  one jitted call on this CPU, timed alone with `block_until_ready` after a
                    warm-up; median and p99 over `calls` calls. The policy decides every step
                    (its call is `Policy.act` for the N UAVs; with the safety filter too); the
                    planner makes a plan every `replan_every` steps (its call is one `plan`).
  compile           the first call's time (trace + compile + run), reported apart.
  episode planning  decision time summed over an episode: calls per episode (the policy: the
                    mean episode length; PSO: its re-planning calls in that length) x median.
  quality           return, UAVs at target, crashed and coverage on the training scene
                    (UAV-v0 with N UAVs), the same evaluation scenarios for both.
Timings depend on what else runs on the machine: run this experiment alone.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxuav import config as jconfig
from jaxuav.experiments import report as rp
from jaxuav.experiments.cells import (EVAL_SEED, baseline_cell, fly_cell, frozen_policy,
                                     num_agents)
from jaxuav.experiments.ctde import CTDEvsIndependent
from jaxuav.experiments.experiment import Experiment, missing
from jaxuav.experiments.grid import Cell
from jaxuav.registry import make_from, make_env
from jaxuav.stats import verdict

QUALITY = (("return", "return", "+.3f"), ("success_rate", "at target", ".1%"),
           ("crash_rate", "crashed", ".2%"), ("coverage", "coverage", ".1%"))


def time_calls(call, calls: int, warmup: int = 20) -> dict:
    """Wall-clock time of `call()` (which returns jax arrays): the first call (compile
    included) and the median, p99 and mean of `calls` further calls, each timed alone."""
    t0 = time.perf_counter()
    jax.block_until_ready(call())
    first = time.perf_counter() - t0
    for _ in range(warmup):
        jax.block_until_ready(call())
    times = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        times[i] = time.perf_counter() - t0
    us = times * 1e6
    return {"first_call_s": first, "median_us": float(np.median(us)),
            "p99_us": float(np.percentile(us, 99)), "mean_us": float(us.mean()),
            "max_us": float(us.max()), "calls": calls}


def _policy_latency(spec: dict, cell_dir: Path) -> dict:
    policy = frozen_policy(cell_dir.parent / spec["policy"])
    env = make_env(policy.config)
    obs, _ = jax.jit(env.reset)(jax.random.key(EVAL_SEED), policy.config.env_params())
    hidden = policy.init_hidden(env.num_agents)
    starts = jnp.ones(env.num_agents, bool)
    return {f"filter_{'on' if on else 'off'}": time_calls(
        lambda on=on: policy.act(obs, hidden, starts, shielded=on), spec["calls"])
        for on in (False, True)}


def _pso_latency(spec: dict, cell_dir: Path) -> dict:
    from jaxuav.baselines.pso import PSOConfig, plan

    config = jconfig.from_dict(spec["config"])
    env, params = make_from(config.env)
    _, state = jax.jit(env.reset)(jax.random.key(EVAL_SEED), params)
    pso = PSOConfig(**spec["pso"])
    keys = iter(jax.random.split(jax.random.key(1), spec["calls"] + 64))
    return {"plan": time_calls(lambda: plan(env, params, state, next(keys), pso)[0],
                               spec["calls"])}


class PlanningSpeed(Experiment):
    name = "planning-speed"
    about = "decision latency and episode planning time: trained policy vs PSO, 2-8 UAVs"

    def parts(self, ctx) -> dict[int, dict[str, Cell]]:
        ctde = CTDEvsIndependent().groups(ctx)
        calls = 50 if ctx.quick else 500
        out = {}
        for n in ctx.counts:
            trained = ctde[(n, "centralised")][0]
            config = jconfig.override(ctx.base(), [f"env.num_uavs={n}"])
            pso = ctx.pso_config(n)
            out[n] = {
                "trained": trained,
                "policy_latency": Cell(
                    f"latency-policy-{trained.name}",
                    {"kind": "latency", "policy": trained.name,
                     "policy_config": trained.spec["config"], "calls": calls},
                    _policy_latency, 0.05),
                "pso_latency": Cell(
                    f"latency-pso-n{n}", {"kind": "latency", "config": config.to_dict(),
                                          "pso": asdict(pso), "calls": calls // 10},
                    _pso_latency, 0.1),
                "filtered_quality": fly_cell(trained, "UAV-v0", True, ctx.episodes),
                "pso_quality": baseline_cell("pso", config, "UAV-v0", ctx.episodes,
                                             pso_config=pso),
            }
        return out

    def cells(self, ctx, records):
        out = []
        ctde = CTDEvsIndependent().groups(ctx)
        for n, part in self.parts(ctx).items():
            # Every CTDE seed (ctde-vs-independent's cells) for the quality over seeds.
            out += [*ctde[(n, "centralised")], part["pso_quality"], part["pso_latency"]]
            if part["trained"].name in records:
                out += [part["policy_latency"], part["filtered_quality"]]
            out += [f for f in self.filtered_seeds(ctx, n) if f.spec["policy"] in records]
        return out

    @staticmethod
    def filtered_seeds(ctx, n: int) -> list[Cell]:
        """Every CTDE seed at n UAVs flown through the safety filter (seed 0's is
        `filtered_quality`), for the filtered quality over seeds."""
        return [fly_cell(c, "UAV-v0", True, ctx.episodes)
                for c in CTDEvsIndependent().groups(ctx)[(n, "centralised")]]

    def report(self, ctx, records):
        pso = ctx.pso_config(num_agents(ctx.base()))  # the settings shared by every team
        rows, data = [], {"rows": [], "pso": {n: asdict(ctx.pso_config(n)) for n in ctx.counts}}
        head = ("| UAVs | planner | compile s | decision median ms | p99 ms | calls per "
                "episode | episode planning s | " + " | ".join(t for _, t, _ in QUALITY) + " |")
        rows += [head, "|" + "---|" * (7 + len(QUALITY))]
        for n, part in self.parts(ctx).items():
            get = {k: records[c.name]["result"] for k, c in part.items() if c.name in records}
            quality = {"policy": get.get("trained", {}).get("eval"),
                       "filtered": get.get("filtered_quality"), "pso": get.get("pso_quality")}
            # Rates as counts with exact intervals (records older than counts hold means).
            quality = {k: rp.with_counts(q, n) if q else q for k, q in quality.items()}
            length = {k: rp.score(q, "episode_length") if q else float("nan")
                      for k, q in quality.items()}
            timed = []
            if "policy_latency" in get:
                for on in ("off", "on"):
                    t = get["policy_latency"][f"filter_{on}"]
                    which = "filtered" if on == "on" else "policy"
                    timed.append((f"MAPPO policy{' + filter' if on == 'on' else ''}", t,
                                  length[which], quality[which]))
            if "pso_latency" in get:
                calls = math.ceil(length["pso"] / pso.replan_every) \
                    if np.isfinite(length["pso"]) else float("nan")
                timed.append(("PSO re-plan", get["pso_latency"]["plan"], calls,
                              quality["pso"]))
            for label, t, calls, q in timed:
                episode_s = calls * t["median_us"] / 1e6
                data["rows"].append({"num_uavs": n, "planner": label, **t,
                                     "calls_per_episode": calls, "episode_planning_s":
                                     episode_s, "quality": q})
                qual = " | ".join(rp.fmt(q.get(k), f) if q else "-" for k, _, f in QUALITY)
                rows.append(f"| {n} | {label} | {t['first_call_s']:.2f} | "
                            f"{t['median_us'] / 1e3:.3f} | {t['p99_us'] / 1e3:.3f} | "
                            f"{calls:.0f} | {episode_s:.3f} | {qual} |")
        every = [c for part in self.parts(ctx).values() for c in part.values()]
        gone = missing(records, every)
        seeds_md, data["over_seeds"] = self._over_seeds(ctx, records, data["rows"])
        md = [f"PSO: {pso.num_particles // num_agents(ctx.base())} particles per UAV "
              f"({', '.join(str(ctx.pso_config(n).num_particles) for n in ctx.counts)} at "
              f"{', '.join(map(str, ctx.counts))} UAVs), {pso.iterations} iterations, horizon "
              f"{pso.horizon} steps in {pso.knots} knots, re-plan every {pso.replan_every} "
              f"steps. Quality: {ctx.episodes} episodes on UAV-v0 with N UAVs (95% interval "
              "over episodes).\n", *rows, "", seeds_md]
        if gone:
            md += ["", f"Missing cells ({len(gone)}): {', '.join(gone)}"]
        data["missing"] = gone
        self._figure(ctx, data["rows"])
        data["figures"] = ["planning-speed.png"]
        return "\n".join(md), data

    def _over_seeds(self, ctx, records, timed: list[dict]) -> tuple[str, dict]:
        """The policy's quality over every CTDE seed, bare and through the filter, against
        PSO's, paired by scenario (each seed's mean return minus PSO's on the same scenarios,
        t over seeds), and the headline ratio: PSO's planning time per decision (a plan's
        median over the steps it covers) over the policy's decision median (bare and
        filtered)."""
        pso = ctx.pso_config(num_agents(ctx.base()))  # replan_every: the same for every team
        ctde = CTDEvsIndependent().groups(ctx)
        lines = ["| UAVs | policy | seeds | return, all seeds | PSO return | minus PSO, "
                 "paired | verdict | crashed (all seeds) | PSO crashed | PSO time per "
                 "decision / policy's |", "|---|---|---|---|---|---|---|---|---|---|"]
        out = {}
        for n, part in self.parts(ctx).items():
            pso_q = records.get(part["pso_quality"].name, {}).get("result")
            if pso_q is None:
                continue
            pso_q = rp.with_counts(pso_q, n)
            t = {r["planner"]: r["median_us"] for r in timed if r["num_uavs"] == n}
            groups = {"MAPPO policy": [records[c.name]["result"]["eval"]
                                       for c in ctde[(n, "centralised")] if c.name in records],
                      "MAPPO policy + filter": [records[c.name]["result"]
                                                for c in self.filtered_seeds(ctx, n)
                                                if c.name in records]}
            for label, done in groups.items():
                if not done:
                    continue
                done = [rp.with_counts(e, n) for e in done]
                d = rp.over_seeds([rp.score(e, "return") - rp.score(pso_q, "return")
                                   for e in done])
                ratio = (t["PSO re-plan"] / pso.replan_every / t[label]
                         if {"PSO re-plan", label} <= set(t) else float("nan"))
                group = rp.group_metrics(done)
                row = {"seeds": len(done), "policy": group, "pso": pso_q, "difference": d,
                       "verdict": verdict(d, "MAPPO higher", "PSO higher", "level"),
                       "per_decision_ratio": ratio}
                out.setdefault(n, {})[label] = row
                lines.append(f"| {n} | {label.removeprefix('MAPPO ')} | {len(done)} | "
                             f"{rp.fmt(group['return'], '+.3f')} | "
                             f"{rp.fmt(pso_q['return'], '+.3f')} | {rp.fmt(d, '+.3f')} | "
                             f"{row['verdict']} | {rp.fmt(group['crash_rate'], '.2%')} | "
                             f"{rp.fmt(pso_q['crash_rate'], '.2%')} | {ratio:.1f}x |")
        return "\n".join(lines), out

    @staticmethod
    def _figure(ctx, rows):
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
        for label in dict.fromkeys(r["planner"] for r in rows):
            mine = [r for r in rows if r["planner"] == label]
            n = [r["num_uavs"] for r in mine]
            axes[0].plot(n, [r["median_us"] / 1e3 for r in mine], "o-", label=label)
            axes[1].plot(n, [r["episode_planning_s"] for r in mine], "o-", label=label)
        for ax, title in zip(axes, ("decision latency, median (ms)",
                                    "planning time per episode (s)")):
            ax.set_yscale("log")
            ax.set_xlabel("UAVs")
            ax.set_title(title)
            ax.grid(alpha=0.3, which="both")
        axes[0].legend(fontsize=8)
        fig.savefig(ctx.report_dir / "planning-speed.png", dpi=90)
        plt.close(fig)
