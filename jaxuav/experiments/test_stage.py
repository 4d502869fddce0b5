"""test-stage (paper Fig. 8): the frozen policies, the classical planners and random actions
on the same held-out scenes, including scenes none of them trained on.

Policies: every default-sensing group of ctde-vs-independent and rnn-placement at the base
team size (MAPPO with LSTM in both, independent critics, no RNN, LSTM in the actor or critic
only, GRU at the best placement), each with all its seeds, and MAPPO through the safety
filter; the reference
controller (bare and filtered), the particle-swarm planner and uniform random actions.
Scenes: UAV-v0 (the training scene), UAV-dense-v0 (16 obstacles), UAV-windy-v0 (gusts and
cross-wind) and UAV-8-v0 (twice the UAVs the policies were trained with).
"""

from __future__ import annotations

from dataclasses import asdict

from jaxuav import config as jconfig
from jaxuav.experiments import report as rp
from jaxuav.experiments.cells import (EVAL_SEED, baseline_cell, fly_cell, num_agents,
                                     paired_return, scene_overrides)
from jaxuav.experiments.ctde import CTDEvsIndependent
from jaxuav.experiments.experiment import Context, Experiment, missing
from jaxuav.experiments.rnn import RNNPlacement
from jaxuav.stats import compare_rates, holm, verdict

SCENES = ("UAV-v0", "UAV-dense-v0", "UAV-windy-v0", "UAV-8-v0")
# --quick leaves out the dense scene: its code paths are the training scene's, but its obstacle
# count is a shape of its own, so every policy and planner would compile for it (a quarter of
# the quick test stage). The windy scene differs in parameter values only and costs nothing.
QUICK_LEAVES_OUT = ("UAV-dense-v0",)
# Episodes flown per cell, in multiples of the experiments' common number (1,000): each policy
# seed twice that, so that a policy's 5 seeds fly 40,000 UAV flights per scene at 4 UAVs; the
# reference controller (bare and filtered) and random actions ten times it (40,000 flights);
# the particle swarm once (its plans take 2-7 minutes per 1,000 episodes here). Returns are
# compared on the common first 1,000, which every cell flew.
POLICY_EPISODES, PLANNER_EPISODES = 2, {"reference": 10, "random": 10, "pso": 1}
BASELINE_LABELS = {("reference", False): "reference controller",
                   ("reference", True): "reference + safety filter",
                   ("pso", False): "particle swarm (PSO)", ("random", False): "random"}


class TestStage(Experiment):
    name = "test-stage"
    about = "paper Fig. 8: frozen policies, reference, PSO and random on held-out scenes"

    @staticmethod
    def scenes(ctx: Context) -> tuple[str, ...]:
        return tuple(s for s in SCENES if not (ctx.quick and s in QUICK_LEAVES_OUT))

    def policy_groups(self, ctx: Context, records: dict) -> dict[str, list]:
        """{label: training cells}, from the other experiments (shared cells)."""
        n = num_agents(ctx.base())
        ctde = CTDEvsIndependent().groups(ctx)
        rnn = RNNPlacement()
        lstm = rnn.lstm_groups(ctx)
        groups = {"MAPPO (CTDE, LSTM in both)": lstm[("default", "both")],
                  "independent critics": ctde[(n, "local")],
                  "no RNN": lstm[("default", "none")],
                  "LSTM in actor only": lstm[("default", "actor")],
                  "LSTM in critic only": lstm[("default", "critic")]}
        gru = rnn.gru_groups(ctx, records)
        for (sensing, p), cells in gru.items():
            if sensing == "default":
                groups[f"GRU in {p[4:]}"] = cells
        return groups

    def fly_cells(self, ctx, records) -> dict[tuple[str, str, bool], list]:
        """{(group, scene, filtered): fly cells}, for the trained cells that exist."""
        out = {}
        for label, cells in self.policy_groups(ctx, records).items():
            for shielded in ((False, True) if label.startswith("MAPPO") else (False,)):
                for scene in self.scenes(ctx):
                    out[(label, scene, shielded)] = [
                        fly_cell(c, scene, shielded, POLICY_EPISODES * ctx.episodes,
                                 ctx.episodes) for c in cells]
        return out

    def baseline_cells(self, ctx) -> dict[tuple[str, bool, str], object]:
        return {(kind, shielded, scene): baseline_cell(
                    kind, ctx.base(), scene, PLANNER_EPISODES[kind] * ctx.episodes, shielded,
                    ctx.pso_config(num_agents(jconfig.override(ctx.base(),
                                                               scene_overrides(scene)))),
                    ctx.episodes)
                for (kind, shielded) in BASELINE_LABELS for scene in self.scenes(ctx)}

    def cells(self, ctx, records):
        training = [c for cells in self.policy_groups(ctx, records).values() for c in cells]
        # rnn-placement's selection flights: they choose its GRU placement, a group here.
        selecting = [f for cells in RNNPlacement().selection_cells(ctx).values() for f in cells
                     if f.spec["policy"] in records]
        flying = [f for cells in self.fly_cells(ctx, records).values() for f in cells
                  if f.spec["policy"] in records]
        return [*self.baseline_cells(ctx).values(), *training, *selecting, *flying]

    def report(self, ctx, records):
        fly = self.fly_cells(ctx, records)
        base = self.baseline_cells(ctx)
        md, data = [], {"scenes": {}, "differences": {}}
        crashes = {}
        bars = {}
        for scene in self.scenes(ctx):
            n = num_agents(jconfig.override(ctx.base(), scene_overrides(scene)))
            rows, seeds, per_seed = {}, {}, {}
            for (label, sc, shielded), cells in fly.items():
                if sc != scene:
                    continue
                name = label + (" + safety filter" if shielded else "")
                done = [rp.with_counts(records[c.name]["result"], n) for c in cells
                        if c.name in records]
                if not done:
                    continue
                rows[f"{name}, all seeds"] = rp.group_metrics(done)
                seeds[f"{name}, all seeds"] = len(done)
                per_seed[name] = [paired_return(r) for r in done]
            planners = {}
            for (kind, shielded, sc), cell in base.items():
                if sc == scene and cell.name in records:
                    label = BASELINE_LABELS[(kind, shielded)]
                    rows[label] = rp.episode_metrics(rp.with_counts(records[cell.name]["result"], n))
                    seeds[label] = "-"
                    planners[label] = paired_return(records[cell.name]["result"])
            bars[scene] = rows
            diffs = _differences(per_seed, planners)
            crashes[scene] = _crash_tests(rows)
            md += [f"### {scene}\n", rp.metrics_table(rows, seeds), "",
                   _differences_table(diffs), ""]
            data["scenes"][scene] = rows
            data["differences"][scene] = diffs
        _adjust_over_scenes(crashes)
        data["crashes_vs_reference"] = crashes
        md += ["### Crashes against the reference controller\n", CRASH_TEXT, "",
               _crash_table(crashes), ""]
        md.insert(0, f"Mean action on the scenarios of evaluation key {EVAL_SEED}: "
                     f"{POLICY_EPISODES * ctx.episodes} episodes per policy seed, "
                     f"{PLANNER_EPISODES['reference'] * ctx.episodes} for the reference "
                     f"controller and random actions, {PLANNER_EPISODES['pso'] * ctx.episodes} "
                     "for the particle swarm (the first episodes of a key are the same "
                     "scenarios whatever the number flown). 'all seeds': mean and 95% "
                     "t-interval over "
                     "training seeds; a planner: 95% interval over episodes. Rates are UAVs "
                     "(of the flights flown, pooled over seeds) with exact 95% intervals and "
                     "their counts. Every policy was trained on UAV-v0 with "
                     f"{num_agents(ctx.base())} UAVs. Below each table: each policy's return "
                     f"minus each planner's on the same {ctx.episodes} scenarios (the first, "
                     "which every cell flew), one difference per training "
                     "seed, with its 95% t-interval over seeds; 'level' where the interval "
                     "holds 0. (No best-seed rows: a seed chosen on the reporting scenarios "
                     "would be reported on the data that chose it.)\n")
        rp.plot_bars(bars, [("return", "return"), ("success_rate", "UAVs at target"),
                            ("crash_rate", "UAVs crashed"), ("coverage", "ground covered")],
                     ctx.report_dir / "test-stage.png", "Test stage: all policies, all scenes")
        groups = self.policy_groups(ctx, records)
        every = [*base.values(), *(c for cells in groups.values() for c in cells),
                 *(f for cells in fly.values() for f in cells)]
        gone = missing(records, every)
        if gone:
            md += [f"Missing cells ({len(gone)}): {', '.join(gone)}"]
        teams = {num_agents(jconfig.override(ctx.base(), scene_overrides(s)))
                 for s in self.scenes(ctx)}
        data.update(missing=gone, figures=["test-stage.png"],
                    pso={n: asdict(ctx.pso_config(n)) for n in sorted(teams)})
        return "\n".join(md), data


def _differences(per_seed: dict[str, list[float]], planners: dict[str, float]) -> dict:
    """{policy: {planner: mean_ci over seeds of (seed's return - planner's) and its verdict}}:
    each seed and the planner flew the same scenarios, so each difference is paired by
    scenario; random actions are left out."""
    out = {}
    for name, returns in per_seed.items():
        out[name] = {}
        for planner, value in planners.items():
            if planner != "random":
                d = rp.over_seeds([r - value for r in returns])
                out[name][planner] = {**d, "verdict": verdict(d, "higher", "lower", "level")}
    return out


REFERENCES = ("reference controller", "reference + safety filter")
CRASH_TEXT = ("Each policy's UAVs crashed (pooled over its seeds) against the reference "
              "controller's, bare and filtered: Fisher's exact one-sided p-values, Holm-adjusted "
              "over the four scenes for each pair, 'fewer' or 'more' where the adjusted p is "
              "below 0.05, 'not shown' otherwise. Fisher's test counts every UAV flight as "
              "independent; UAVs of one episode are not quite (benchmarks/safety.py pairs "
              "them episode by episode).")


def _crash_tests(rows: dict) -> dict:
    """{policy: {reference: compare_rates of their crash rates}} for every policy row."""
    refs = [r for r in REFERENCES if r in rows]
    return {name: {ref: compare_rates(row["crash_rate"], rows[ref]["crash_rate"])
                   for ref in refs}
            for name, row in rows.items() if name.endswith("all seeds")}


def _adjust_over_scenes(crashes: dict) -> None:
    """Holm over the scenes for each (policy, reference), in place: "p_fewer_holm",
    "p_more_holm" and the verdict."""
    pairs = {(name, ref) for tests in crashes.values() for name, t in tests.items() for ref in t}
    for name, ref in pairs:
        scenes = [s for s in crashes if ref in crashes[s].get(name, {})]
        tests = [crashes[s][name][ref] for s in scenes]
        for side in ("fewer", "more"):
            for t, q in zip(tests, holm([t[f"p_a_{side}"] for t in tests])):
                t[f"p_{side}_holm"] = q
        for t in tests:
            t["verdict"] = "fewer" if t["p_fewer_holm"] < 0.05 else \
                "more" if t["p_more_holm"] < 0.05 else "not shown"


def _crash_table(crashes: dict) -> str:
    lines = ["| scene | policy | " + " | ".join(f"vs {r}" for r in REFERENCES) + " |",
             "|---|---|" + "---|" * len(REFERENCES)]
    for scene, tests in crashes.items():
        for name, t in tests.items():
            cells = [f"{t[r]['verdict']} (p fewer {t[r]['p_fewer_holm']:.2g}, more "
                     f"{t[r]['p_more_holm']:.2g})" if r in t else "-" for r in REFERENCES]
            lines.append(f"| {scene} | {name.removesuffix(', all seeds')} | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines)


def _differences_table(diffs: dict) -> str:
    planners = list(dict.fromkeys(p for d in diffs.values() for p in d))
    lines = ["| return minus | " + " | ".join(planners) + " |",
             "|---|" + "---|" * len(planners)]
    for name, d in diffs.items():
        lines.append(f"| {name} | " + " | ".join(
            f"{rp.fmt(d[p], '+.3f')} {d[p]['verdict']}" if p in d else "-" for p in planners)
            + " |")
    return "\n".join(lines)
