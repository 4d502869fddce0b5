"""rnn-placement (paper Fig. 6): where the recurrent layers go, in static and moving worlds.

rnn = none | actor | critic | both with LSTM cells at 4 UAVs, at least 5 seeds each, in four
scenes:
  default  the default sensing (16 range rays, 50 m sensing radius);
  reduced  UAV-reduced-sensing-v0: no range rays and a 20 m sensing radius, so a UAV sees an
           obstacle or a neighbour only when close and must remember what it has passed;
  dynamic  UAV-dynamic-v0: three intruders crossing the corridor;
  faulty   UAV-dynamic-noisy-v0: the intruders through noisy sensors that drop half their
           returns, one second late.
The static scenes add GRU cells at the best recurrent LSTM placement (the highest mean return
on scenarios of the selection key, disjoint from the reported ones; its cells appear once
every LSTM cell of that scene is flown there); the moving ones a frame-stacking baseline
instead (no RNN, the last 4 observations), and the dynamic scene a safety check: its best
placement through the filter, with the planners, on the reported scenarios.
One check: none and both under reduced sensing (--quick: default), seed 0, twice the steps.
"""
from __future__ import annotations

import numpy as np

from jaxuav.experiments import report as rp
from jaxuav.stats import verdict, welch
from jaxuav.experiments.cells import (EVAL_SEED, SELECTION_SEED, baseline_cell, fly_cell,
                                     num_agents, scene_overrides)
from jaxuav.experiments.experiment import Context, Experiment, missing, results_of

PLACEMENTS = ("none", "actor", "critic", "both")
SCENES = {"default": "UAV-v0", "reduced": "UAV-reduced-sensing-v0",
          "dynamic": "UAV-dynamic-v0", "faulty": "UAV-dynamic-noisy-v0"}
SENSING = {"default": [], **{s: scene_overrides(SCENES[s]) for s in list(SCENES)[1:]}}
# The scenes of the moving world: they add the frame-stacking baseline (no RNN, the last
# FRAMES observations) and leave out the GRU cells.
MOVING = ("dynamic", "faulty")
# --quick leaves out the reduced and the faulty scenes: the default one runs every code path of
# the static world (the GRU placement chosen, the check), the dynamic one every code path of the
# moving world (frame stacking, the safety section), and each scene costs the quick run 5 more
# programs.
QUICK_LEAVES_OUT = ("reduced", "faulty")
CHECK_SCENE = "reduced"  # the check's scene (--quick: default)
FRAMES = 4
STACK = f"frames-{FRAMES}"
MIN_SEEDS = 5
# The dynamic scene's safety goal: the best placement flown through the filter, with the
# reference controller (bare and filtered) and the particle swarm on the same scenarios.
PSO_EPISODES = 200


class RNNPlacement(Experiment):
    name = "rnn-placement"
    about = "paper Fig. 6: no RNN / actor / critic / both (LSTM), GRU at the best placement"

    @staticmethod
    def sensings(ctx: Context) -> dict[str, list[str]]:
        """{scene: its overrides} of this invocation (--quick: without QUICK_LEAVES_OUT)."""
        return {s: o for s, o in SENSING.items() if not (ctx.quick and s in QUICK_LEAVES_OUT)}

    def lstm_groups(self, ctx: Context) -> dict[tuple[str, str], list]:
        """{(scene, placement): training cells}, with the frame-stacking group of the moving
        scenes."""
        seeds = range(ctx.num_seeds(MIN_SEEDS))
        groups = {(sensing, p): [ctx.train([*extra, f"rnn={p}", "cell=lstm"], s) for s in seeds]
                  for sensing, extra in self.sensings(ctx).items() for p in PLACEMENTS}
        for sensing in MOVING:
            if sensing not in self.sensings(ctx):
                continue
            groups[(sensing, STACK)] = [ctx.train([*SENSING[sensing], "rnn=none",
                                                   f"frames={FRAMES}"], s) for s in seeds]
        return groups

    def selection_cells(self, ctx: Context) -> dict[tuple[str, str], list]:
        """{(sensing, placement): fly cells} of every recurrent LSTM placement on half as
        many scenarios of the selection key as are reported: the GRU placement is chosen on
        these, never on the reported scenarios."""
        return {(sensing, p): [fly_cell(c, SCENES[sensing], False, ctx.episodes // 2,
                                        eval_seed=SELECTION_SEED) for c in cells]
                for (sensing, p), cells in self.lstm_groups(ctx).items()
                if p in PLACEMENTS[1:]}

    def selection_returns(self, ctx: Context, records: dict, sensing: str) -> dict | None:
        """{placement: mean over seeds of the selection cells' mean return}, once every
        selection cell of the sensing is done (None before)."""
        cells = {p: c for (s, p), c in self.selection_cells(ctx).items() if s == sensing}
        if any(missing(records, c) for c in cells.values()):
            return None
        return {p: float(np.mean([rp.score(r, "return") for r in results_of(records, c)]))
                for p, c in cells.items()}

    def best(self, ctx: Context, records: dict, sensing: str) -> str | None:
        """The recurrent LSTM placement with the highest mean return on the selection
        scenarios, once they are all flown."""
        means = self.selection_returns(ctx, records, sensing)
        return None if means is None else max(means, key=means.get)

    def gru_groups(self, ctx, records) -> dict[tuple[str, str], list]:
        out = {}
        for sensing, extra in self.sensings(ctx).items():
            p = self.best(ctx, records, sensing) if sensing not in MOVING else None
            if p is not None:
                out[(sensing, f"gru-{p}")] = [ctx.train([*extra, f"rnn={p}", "cell=gru"], s)
                                              for s in range(ctx.num_seeds(MIN_SEEDS))]
        return out

    def check_scene(self, ctx) -> str:
        return CHECK_SCENE if CHECK_SCENE in self.sensings(ctx) else "default"

    def check_cells(self, ctx) -> dict[str, object]:
        return {p: ctx.train([*SENSING[self.check_scene(ctx)], f"rnn={p}", "cell=lstm",
                              f"total_timesteps={2 * ctx.steps}"], 0) for p in ("none", "both")}

    def cells(self, ctx, records):
        groups = {**self.lstm_groups(ctx), **self.gru_groups(ctx, records)}
        order = [cells[s] for s in range(max(map(len, groups.values())))
                 for cells in groups.values() if s < len(cells)]
        selecting = [f for cells in self.selection_cells(ctx).values() for f in cells
                     if f.spec["policy"] in records]
        return (order + selecting + list(self.check_cells(ctx).values())
                + list(self.safety_cells(ctx, records).values()))

    def safety_cells(self, ctx: Context, records: dict) -> dict[str, object]:
        """The dynamic scene's safety check, once its best placement is chosen: that
        placement's seeds through the filter, and the planners, on the reported scenarios."""
        scene, best = SCENES["dynamic"], self.best(ctx, records, "dynamic")
        if best is None:
            return {}
        trained = self.lstm_groups(ctx)[("dynamic", best)]
        base = ctx.base()
        out = {f"policy-{i}": fly_cell(c, scene, True, ctx.episodes)
               for i, c in enumerate(trained)}
        out["reference"] = baseline_cell("reference", base, scene, ctx.episodes)
        out["reference-filtered"] = baseline_cell("reference", base, scene, ctx.episodes, True)
        pso = min(PSO_EPISODES, ctx.episodes)
        out["pso"] = baseline_cell("pso", base, scene, pso, pso_config=ctx.pso_config(4))
        return out

    def report(self, ctx, records):
        groups = {**self.lstm_groups(ctx), **self.gru_groups(ctx, records)}
        # A group's rates: its seeds' UAV flights pooled, as counts with exact intervals.
        n = num_agents(ctx.base())
        evals = {g: [rp.with_counts(r["eval"], n) for r in results_of(records, c)]
                 for g, c in groups.items()}

        def scores(g, key="return"):
            return [rp.score(e, key) for e in evals.get(g, [])]

        md, data = [], {"tables": {}, "answers": {}, "best_lstm_placement": {}}
        for sensing in self.sensings(ctx):
            rows = {_label(p): rp.group_metrics(evals[(s, p)]) for (s, p) in groups
                    if s == sensing and evals[(s, p)]}
            seeds = {_label(p): len(evals[(s, p)]) for (s, p) in groups
                     if s == sensing and evals[(s, p)]}
            best = self.best(ctx, records, sensing)
            others = PLACEMENTS[1:] + ((STACK,) if sensing in MOVING else ())
            answers = {f"{p} - none": welch(scores((sensing, p)), scores((sensing, "none")))
                       for p in others}
            if best and (sensing, f"gru-{best}") in groups:
                answers[f"gru-{best} - {best}"] = welch(scores((sensing, f"gru-{best}")),
                                                          scores((sensing, best)))
            if best and sensing in MOVING:
                answers[f"{best} - {STACK}"] = welch(scores((sensing, best)),
                                                     scores((sensing, STACK)))
            md += [f"### {sensing} sensing\n", "Mean and 95% t-interval over training seeds; "
                   "rates: the seeds' UAV flights pooled, with exact 95% intervals and counts.\n",
                   rp.metrics_table(rows, seeds, "RNN placement"),
                   "", "| difference in return (Welch 95%) | value | verdict |",
                   "|---|---|---|"]
            md += [f"| {k} | {rp.fmt(d, '+.3f')} | "
                   f"{verdict(d, 'first better', 'second better')} |"
                   for k, d in answers.items()]
            chosen = self.selection_returns(ctx, records, sensing)
            md.append(f"\nbest recurrent LSTM placement, chosen on {ctx.episodes // 2} "
                      f"scenarios of the selection key {SELECTION_SEED} per seed (disjoint from "
                      f"the reported key {EVAL_SEED}): {best or 'pending (cells missing)'}"
                      + (" (mean return " + ", ".join(f"{p} {v:+.3f}" for p, v in chosen.items())
                         + ")" if chosen else "") + "\n")
            data.setdefault("selection", {})[sensing] = chosen
            speed = self.convergence(groups, records, sensing)
            md += ["How fast each placement learns: the training return averaged over every "
                   "update (the area under the learning curve per env step; higher is "
                   "faster), 95% over seeds, and its difference to no RNN (Welch 95%).\n",
                   "| RNN placement | mean training return | minus no RNN | verdict |",
                   "|---|---|---|---|"]
            md += [f"| {_label(p)} | {rp.fmt(v['mean'], '+.3f')} | "
                   f"{rp.fmt(v['minus_none'], '+.3f')} | "
                   f"{verdict(v['minus_none'], 'faster', 'slower') if p != 'none' else ''} |"
                   for p, v in speed.items()]
            md.append("")
            data.setdefault("convergence", {})[sensing] = speed
            data["tables"][sensing] = rows
            data["seeds"] = {**data.get("seeds", {}), sensing: seeds}
            data["answers"][sensing] = answers
            data["best_lstm_placement"][sensing] = best
        checks = self.check_cells(ctx)
        one_x = self.lstm_groups(ctx)
        scene = self.check_scene(ctx)
        md += [f"Check, {scene} sensing, seed 0: {ctx.steps:,} against {2 * ctx.steps:,} env "
               "steps (return, at target)\n", "| rnn | 1x | 2x |", "|---|---|---|"]
        data["check"] = {}
        for p, cell in checks.items():
            first = one_x[(scene, p)][0]
            pair = [records[c.name]["result"]["eval"] if c.name in records else None
                    for c in (first, cell)]
            data["check"][p] = pair
            md.append(f"| {p} | {rp.pair(pair[0])} | {rp.pair(pair[1])} |")
        safety = self.safety_cells(ctx, records)
        md += self.safety_section(safety, records, n, data, self.best(ctx, records, "dynamic"))
        every = [c for cells in groups.values() for c in cells] + list(checks.values()) + [
            f for cells in self.selection_cells(ctx).values() for f in cells] + list(
            safety.values())
        gone = missing(records, every)
        if gone:
            md += ["", f"Missing cells ({len(gone)}): {', '.join(gone)}"]
        data["missing"] = gone
        panels = {f"{s} sensing": {_label(p): [r["curve"] for r in results_of(records, c)]
                                   for (s2, p), c in groups.items() if s2 == s}
                  for s in self.sensings(ctx)}
        rp.plot_curves(panels, [("return", "return"), ("success_rate", "UAVs at target")],
                       ctx.report_dir / "rnn-placement.png",
                       "Recurrent layers: where they go (training curves)")
        data["figures"] = ["rnn-placement.png"]
        return "\n".join(md), data

    @staticmethod
    def safety_section(cells: dict, records: dict, n: int, data: dict, best: str | None
                       ) -> list[str]:
        """The dynamic scene through the safety filter: the best placement's seeds pooled,
        and the planners, on the reported scenarios (rates with exact intervals)."""
        if not cells:
            return []
        done = [rp.with_counts(records[c.name]["result"], n) for k, c in cells.items()
                if k.startswith("policy-") and c.name in records]
        rows, seeds = {}, {}
        if done:
            label = f"{_label(best)} + safety filter"
            rows[label], seeds[label] = rp.group_metrics(done), len(done)
        for key, label in (("reference", "reference controller"),
                           ("reference-filtered", "reference controller + safety filter"),
                           ("pso", "particle swarm (PSO)")):
            if cells[key].name in records:
                rows[label] = rp.episode_metrics(rp.with_counts(
                    records[cells[key].name]["result"], n))
                seeds[label] = "-"
        data["dynamic_safety"] = rows
        return ["### The dynamic scene through the safety filter\n",
                f"{SCENES['dynamic']}, the scenarios of key {EVAL_SEED} (the particle swarm "
                f"flies the first {cells['pso'].spec['episodes']}); crashes include collisions "
                "with the intruders. Goal: at most 0.5% of UAVs crashed and at least 95% at "
                "their target for the best placement.\n",
                rp.metrics_table(rows, seeds), ""]

    @staticmethod
    def convergence(groups: dict, records: dict, sensing: str) -> dict[str, dict]:
        """{placement: {"mean": mean_ci over seeds of the training return averaged over
        every update, "minus_none": Welch difference to no RNN}} of one sensing."""
        auc = {p: [float(np.mean(r["curve"]["return"])) for r in results_of(records, c)]
               for (s, p), c in groups.items() if s == sensing}
        return {p: {"mean": rp.over_seeds(v),
                    "minus_none": None if p == "none" else welch(v, auc.get("none", []))}
                for p, v in auc.items() if v}


def _label(placement: str) -> str:
    if placement == STACK:
        return f"frame stack ({FRAMES}), no RNN"
    if placement.startswith("gru-"):
        return f"GRU in {placement[4:]}"
    return "no RNN" if placement == "none" else f"LSTM in {placement}"

