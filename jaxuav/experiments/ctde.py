"""ctde-vs-independent (paper Fig. 5): a centralised critic against local critics, 2-8 UAVs.

critic=centralised (MAPPO, CTDE) against critic=local (independent PPO: each UAV's critic
sees only its own observation) at 2, 4, 6 and 8 UAVs (2 and 4 with --quick), the default
config otherwise; at least 5 seeds at 4 UAVs and 3 at the other counts. Questions: does CTDE
beat independent learning at each N, and does performance per UAV drop past 6 UAVs? Every return and rate is a mean
over UAVs (r_time, r_safety and r_coverage are means over the team), so numbers at
different N are per-UAV numbers. One check: seed 0 at 4 UAVs trained for twice the steps.
"""

from __future__ import annotations

from jaxuav.experiments import report as rp
from jaxuav.stats import verdict, welch
from jaxuav.experiments.experiment import Context, Experiment, missing, results_of

CRITICS = {"centralised": "CTDE (centralised critic)", "local": "independent (local critic)"}
MIN_SEEDS = {2: 3, 4: 5, 6: 3, 8: 3}


class CTDEvsIndependent(Experiment):
    name = "ctde-vs-independent"
    about = "paper Fig. 5: centralised vs local critics at 2, 4, 6, 8 UAVs"

    def groups(self, ctx: Context) -> dict[tuple[int, str], list]:
        return {(n, critic): [ctx.train([f"env.num_uavs={n}", f"critic={critic}"], s)
                              for s in range(ctx.num_seeds(MIN_SEEDS[n]))]
                for n in ctx.counts for critic in CRITICS}

    def check_cells(self, ctx: Context) -> dict[str, object]:
        return {critic: ctx.train([f"critic={critic}", f"total_timesteps={2 * ctx.steps}",
                                   "env.num_uavs=4"], 0) for critic in CRITICS}

    def cells(self, ctx, records):
        groups = self.groups(ctx)
        # Seed-major order: an invocation stopped early leaves every group with some seeds.
        order = [cells[s] for s in range(max(map(len, groups.values())))
                 for cells in groups.values() if s < len(cells)]
        return order + list(self.check_cells(ctx).values())

    def report(self, ctx, records):
        groups = self.groups(ctx)
        # A group's rates: its seeds' UAV flights pooled, as counts with exact intervals.
        evals = {g: [rp.with_counts(r["eval"], g[0]) for r in results_of(records, c)]
                 for g, c in groups.items()}
        metrics = {g: rp.group_metrics(e) for g, e in evals.items() if e}
        rows = {f"{n} UAVs, {CRITICS[c]}": metrics[(n, c)] for n, c in groups
                if (n, c) in metrics}
        seeds = {f"{n} UAVs, {CRITICS[c]}": len(evals[(n, c)]) for n, c in groups
                 if (n, c) in metrics}

        def scores(g, key):
            return [rp.score(e, key) for e in evals.get(g, [])]

        answers = []
        for n in ctx.counts:
            d_ret = welch(scores((n, "centralised"), "return"), scores((n, "local"), "return"))
            d_suc = welch(scores((n, "centralised"), "success_rate"),
                             scores((n, "local"), "success_rate"))
            answers.append({"num_uavs": n, "return_difference": d_ret,
                            "success_difference": d_suc,
                            "verdict": verdict(d_ret, "CTDE better", "independent better")})
        scaling = []
        for a, b in zip(ctx.counts, ctx.counts[1:]):
            d = welch(scores((b, "centralised"), "return"), scores((a, "centralised"), "return"))
            s = welch(scores((b, "centralised"), "success_rate"),
                         scores((a, "centralised"), "success_rate"))
            scaling.append({"from": a, "to": b, "return_change": d, "success_change": s,
                            "verdict": verdict(d, "rises", "drops", "no clear change")})
        checks = self.check_cells(ctx)
        check = {c: records[cell.name]["result"]["eval"] for c, cell in checks.items()
                 if cell.name in records}
        one_x = {c: records[groups[(4, c)][0].name]["result"]["eval"] for c in CRITICS
                 if groups[(4, c)][0].name in records}
        every = [c for cells in groups.values() for c in cells] + list(checks.values())
        self._figure(ctx, groups, records)
        md = [f"Final metrics (mean action, {ctx.episodes} evaluation episodes per seed; mean "
              f"and 95% t-interval over training seeds; rates: the seeds' UAV flights pooled, "
              f"with exact 95% intervals and counts; {ctx.steps:,} env steps per seed)\n",
              rp.metrics_table(rows, seeds, "UAVs, critic"), "",
              "CTDE minus independent (Welch 95% interval over seeds)\n",
              "| UAVs | return | at target | verdict |", "|---|---|---|---|"]
        md += [f"| {a['num_uavs']} | {rp.fmt(a['return_difference'], '+.3f')} | "
               f"{rp.fmt(a['success_difference'], '+.1%')} | {a['verdict']} |" for a in answers]
        md += ["", "CTDE per-UAV performance as the team grows (Welch 95% interval)\n",
               "| from -> to | return change | at target change | return |", "|---|---|---|---|"]
        md += [f"| {s['from']} -> {s['to']} | {rp.fmt(s['return_change'], '+.3f')} | "
               f"{rp.fmt(s['success_change'], '+.1%')} | {s['verdict']} |" for s in scaling]
        if check or one_x:
            md += ["", f"Check, seed 0 at 4 UAVs: {ctx.steps:,} against {2 * ctx.steps:,} env "
                   "steps (return, at target)\n", "| critic | 1x | 2x |", "|---|---|---|"]
            for c in CRITICS:
                md.append(f"| {c} | {rp.pair(one_x.get(c))} | {rp.pair(check.get(c))} |")
        gone = missing(records, every)
        if gone:
            md += ["", f"Missing cells ({len(gone)}): {', '.join(gone)}"]
        data = {"table": {k: v for k, v in rows.items()}, "seeds": seeds, "answers": answers,
                "scaling": scaling, "check_2x": check, "check_1x": one_x, "missing": gone,
                "figures": ["ctde-vs-independent.png"]}
        return "\n".join(md), data

    def _figure(self, ctx, groups, records):
        panels = {f"{n} UAVs": {CRITICS[c]: [r["curve"] for r in
                                             results_of(records, groups[(n, c)])]
                                for c in CRITICS} for n in ctx.counts}
        rp.plot_curves(panels, [("return", "return"), ("success_rate", "UAVs at target")],
                       ctx.report_dir / "ctde-vs-independent.png",
                       "Centralised vs local critics (training curves)")

