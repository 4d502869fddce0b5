"""trade-off: the coverage-time-safety front that fixed weights reach, and whether one
weight-conditioned policy follows ω across it.

Cells (4 UAVs, the default config otherwise, the experiment's env steps per cell, 3 seeds):
  front    a fixed-weight policy at each ω of FRONT: the 5-per-edge simplex grid's points
           that keep a safety weight of at least 0.25 (10 ω);
  corners  the ω without safety weight (CORNERS) trained through the safety filter
           (shield=train), since bare they learn to crash (every UAV at (1, 0, 0));
  methods  weights=conditioned policies (one network for every ω, as in Abels et al. 2019,
           "Dynamic weights in multi-objective deep RL"), each with the env steps of ONE fixed
           policy (the budget the goals compare at), by METHODS: ω drawn uniformly on the
           simplex (today's default); ω drawn near the corners and edges (Dirichlet 0.3), so
           the extremes are trained as often as the middle; ω as relative importance
           (objective_scale=batch: each objective's advantage in units of its own spread
           before the weighting, since the safety return's spread is several times the
           others' and outvotes ω otherwise);
  discount three fixed ω (DISCOUNTED) and the uniform conditioned policy trained again with
           gamma = DISCOUNT (0.999 against 0.99): the returns an operator weighs are
           undiscounted, and at 0.99 a survey that delays the arrival by 30 s costs 45% of
           the arrival bonus, which may be what keeps every policy's coverage alike;
  check    seed 0 of two fixed ω (CHECK) at twice the steps: whether the figures still rise.
Every fixed policy flies the reported scenarios bare and through the filter; every conditioned
one flies them at each ω of EVAL (the 15-point grid and the three contrasts of
`jaxuav.front.contrasts`), bare and through the filter.

The report gives the attainable front (what each fixed ω does, bare and filtered), which
fixed policies are safe (at most SAFE_BARE of their UAVs crashed bare, or SAFE_FILTERED
through the filter), and per method the goals: its ω-weighted return against the fixed
policy of each ω (paired by seed), the share of the safe fixed policies' coverage range it
spans, its time to target at time first against the fastest safe fixed policy, and its worst
crash rate through the filter.
"""

from __future__ import annotations

import numpy as np

from jaxuav import pareto
from jaxuav.experiments import report as rp
from jaxuav.experiments.cells import compose_cell, fly_cell, front_cell
from jaxuav.experiments.experiment import Context, Experiment, missing
from jaxuav.front import contrasts
from jaxuav.stats import paired, rate

OBJECTIVES = ("time", "safety", "coverage")
FRONT = [tuple(float(x) for x in w) for w in pareto.simplex_grid(5) if w[1] >= 0.25]
CORNERS = [(1.0, 0.0, 0.0), (0.5, 0.0, 0.5), (0.0, 0.0, 1.0)]
CONTRASTS = {k: tuple(float(x) for x in np.round(w, 6)) for k, w in contrasts(OBJECTIVES).items()}
EVAL = [tuple(float(x) for x in w) for w in pareto.simplex_grid(5)] + list(CONTRASTS.values())
# The returns reported (and an operator's objectives) are undiscounted; training discounts by
# gamma = 0.99, which costs a survey that delays the arrival by 60 steps 45% of its bonus.
# These ω are trained again at DISCOUNT, and the conditioned policy with them.
DISCOUNT = 0.999
DISCOUNTED = [(0.0, 0.25, 0.75), (0.25, 0.25, 0.5), (0.75, 0.25, 0.0)]
# How a fixed policy was trained: its group's variant (the label's suffix) and overrides.
VARIANTS = {"": [], "filter in training": ["shield=train"],
            f"γ = {DISCOUNT}": [f"gamma={DISCOUNT}"]}
METHODS = {"uniform ω": ["weights=conditioned"],
           "ω near the corners": ["weights=conditioned", "weights_concentration=0.3"],
           "ω as relative importance": ["weights=conditioned", "objective_scale=batch"],
           f"uniform ω, γ = {DISCOUNT}": ["weights=conditioned", f"gamma={DISCOUNT}"]}
CHECK = [(0.0, 0.25, 0.75), (0.25, 0.75, 0.0)]
# --quick: one front ω, one corner, two methods (every table, figure and code path).
QUICK_FRONT, QUICK_CORNERS = [(0.0, 0.5, 0.5)], [(0.0, 0.0, 1.0)]
QUICK_METHODS = ("uniform ω", "ω as relative importance")
SAFE_BARE, SAFE_FILTERED = 0.02, 0.005  # "safe": crashed UAVs at most this share
TIME_WITHIN, COVERAGE_SPAN = 0.05, 0.8  # the goals: time to target, share of coverage range
MIN_SEEDS = 3


def label(w) -> str:
    return "(" + ", ".join(f"{x:.2f}" for x in w) + ")"


class TradeOff(Experiment):
    name = "trade-off"
    about = "fixed-weight front and weight-conditioned methods: does ω steer the behaviour?"
    # What it trains (the module's constants; a variant of the experiment changes these).
    front, corners, discounted, methods, check = FRONT, CORNERS, DISCOUNTED, METHODS, CHECK
    quick_methods = QUICK_METHODS
    # Methods that differ from another in one thing, compared with it seed by seed:
    # {what differs: (method, the method it changes)}.
    ablations = {"ω as relative importance (objective_scale = batch)":
                 ("ω as relative importance", "uniform ω")}
    objectives: list[str] = []  # env overrides of every cell: how the objectives are defined
    # Methods that are other methods' policies flown as one, by regions of ω: {method: (cell
    # tag, member methods, [(component, least weight) of each member but the last])}.
    composed: dict[str, tuple] = {}

    def fixed_groups(self, ctx: Context) -> dict[tuple, list]:
        """{(ω, variant): training cells per seed} (variants: VARIANTS)."""
        front, corners = (QUICK_FRONT, QUICK_CORNERS) if ctx.quick else (self.front,
                                                                          self.corners)
        which = [(w, "") for w in front] + [(w, "filter in training") for w in corners]
        which += [] if ctx.quick else [(w, f"γ = {DISCOUNT}") for w in self.discounted]
        seeds = range(ctx.num_seeds(MIN_SEEDS))
        return {(w, v): [self.train(ctx, [f"env.reward_weights={list(w)}", *VARIANTS[v]], s)
                         for s in seeds] for w, v in which}

    def method_groups(self, ctx: Context) -> dict[str, list]:
        """{method: its policy's cells per seed}: training cells, then the compositions of
        other methods' policies of the same seed (`composed`)."""
        groups = {m: [self.train(ctx, o, s) for s in range(ctx.num_seeds(MIN_SEEDS))]
                  for m, o in self.methods.items() if not ctx.quick or m in self.quick_methods}
        for m, (tag, members, where) in self.composed.items():
            if all(member in groups for member in members):
                groups[m] = [compose_cell(tag, list(cells), where)
                             for cells in zip(*(groups[member] for member in members))]
        return groups

    def check_cells(self, ctx: Context) -> dict[tuple, object]:
        return {w: self.train(ctx, [f"env.reward_weights={list(w)}",
                                    f"total_timesteps={2 * ctx.steps}"], 0)
                for w in (self.check if not ctx.quick else QUICK_FRONT[:1])}

    def train(self, ctx: Context, overrides: list[str], seed: int):
        return ctx.train([*overrides, *self.objectives], seed)

    def filtered(self, ctx: Context, cell):
        """The filtered flight of a fixed policy on the scenarios it was evaluated on."""
        return fly_cell(cell, cell.spec["config"]["env"]["id"], True, ctx.episodes)

    def fronts(self, ctx: Context, cell, shielded: bool):
        return front_cell(cell, np.asarray(EVAL), shielded, ctx.episodes)

    def cells(self, ctx, records):
        fixed, methods = self.fixed_groups(ctx), self.method_groups(ctx)
        order = []
        for s in range(ctx.num_seeds(MIN_SEEDS)):  # seed-major: a stopped run has every ω
            order += [g[s] for g in fixed.values()] + [g[s] for g in methods.values()]
        flights = [self.filtered(ctx, c) for g in fixed.values() for c in g
                   if c.name in records]
        flights += [self.fronts(ctx, c, sh) for g in methods.values() for c in g
                    if c.name in records for sh in (False, True)]
        # A finished policy's flights first: they are cheap, and the tables fill seed by seed.
        return flights + order + list(self.check_cells(ctx).values())

    # ------------------------------------------------------------------------------- report
    def report(self, ctx, records):
        fixed, methods = self.fixed_groups(ctx), self.method_groups(ctx)
        rows = {}
        for (w, variant), group in fixed.items():
            bare = [records[c.name]["result"]["eval"] for c in group if c.name in records]
            filt = [records[f.name]["result"] for c in group
                    if (f := self.filtered(ctx, c)).name in records]
            if bare:
                rows[(w, variant)] = {"bare": _behaviour(bare), "filtered":
                                               _behaviour(filt) if filt else None,
                                               "seeds": len(bare)}
        safe = _safe_reach(rows)
        per_method = {m: self.method_result(ctx, records, m, group, fixed, safe)
                      for m, group in methods.items()}
        checks = {label(w): _check(records, fixed.get((w, ""), []), cell)
                  for w, cell in self.check_cells(ctx).items()}
        self._figures(ctx, records, fixed, methods)
        ablations = {what: self.ablation(ctx, records, methods[a], methods[b])
                     for what, (a, b) in self.ablations.items()
                     if a in methods and b in methods}
        md = [self._front_md(ctx, rows, safe), "", self._methods_md(per_method), "",
              *[_ablation_md(what, *self.ablations[what], d) for what, d in ablations.items()
                if d],
              "Check, seed 0: the figures at the experiment's steps and at twice them "
              "(return, coverage, crashed)\n", "| ω | 1x | 2x |", "|---|---|---|"]
        md += [f"| {w} | {c['1x']} | {c['2x']} |" for w, c in checks.items()]
        gone = missing(records, self.cells(ctx, records))
        if gone:
            md += ["", f"Missing cells ({len(gone)}): {', '.join(gone)}"]
        data = {"front": {f"{label(w)} {v}".strip(): r for (w, v), r in rows.items()},
                "safe_reach": safe, "methods": per_method, "ablations": ablations,
                "check_2x": checks, "missing": gone,
                "figures": ["trade-off-curves.png", "trade-off-behaviour.png"]}
        return "\n".join(md), data

    def ablation(self, ctx, records, group, other) -> dict:
        """group's flights minus other's at every EVAL ω, paired by seed (the seeds both
        have), bare and through the filter: {ω: {"<how> <what>": mean and interval}}; {} with
        fewer than 2 such seeds."""
        def points(cell, shielded):
            f = self.fronts(ctx, cell, shielded)
            return records[f.name]["result"]["points"] if f.name in records else None

        out = {}
        for how, shielded in (("bare", False), ("filtered", True)):
            pairs = [(a, b) for ca, cb in zip(group, other)
                     if (a := points(ca, shielded)) and (b := points(cb, shielded))]
            if len(pairs) < 2:
                return {}
            for i, w in enumerate(EVAL):
                for what in ("return", "coverage", "crash_rate"):
                    d = paired(*zip(*[(a[i][what]["mean"], b[i][what]["mean"])
                                      for a, b in pairs]))
                    out.setdefault(label(w), {})[f"{how} {what}"] = {**d, "seeds": len(pairs)}
        return out

    def method_result(self, ctx, records, method, group, fixed, safe) -> dict:
        """One method's flights at EVAL (bare and filtered, per seed) and its goals."""
        def points(cell, shielded):
            f = self.fronts(ctx, cell, shielded)
            return records[f.name]["result"]["points"] if f.name in records else None

        per_seed = {sh: [points(c, sh) for c in group] for sh in (False, True)}
        fronts = {sh: [p for p in pts if p is not None] for sh, pts in per_seed.items()}
        if not fronts[False]:
            return {"seeds": 0}
        out = {"seeds": len(fronts[False]), "at": {}}
        for how, seeds in (("bare", fronts[False]), ("filtered", fronts[True])):
            for i, w in enumerate(EVAL):
                if seeds:
                    out["at"].setdefault(label(w), {})[how] = _behaviour(
                        [pts[i] for pts in seeds])
        # Goal 1: ω-weighted return against the fixed policy of that ω, paired by seed, both
        # flown bare and both flown through the filter.
        def fixed_return(cell, shielded):
            name = self.filtered(ctx, cell).name if shielded else cell.name
            if name not in records:
                return None
            result = records[name]["result"]
            return (result if shielded else result["eval"])["return"]["mean"]

        for shielded, key in ((False, "return_minus_fixed"),
                              (True, "return_minus_fixed_filtered")):
            versus = {}
            for (w, variant), cells in fixed.items():
                # Against the policies trained at the same discount as this method.
                if w not in EVAL or variant.startswith("γ") != (f"γ = {DISCOUNT}" in method):
                    continue
                i = EVAL.index(w)
                pairs = [(pts[i]["return"]["mean"], theirs)
                         for pts, c in zip(per_seed[shielded], cells)
                         if pts is not None and (theirs := fixed_return(c, shielded)) is not None]
                if len(pairs) >= 2:
                    d = paired(*zip(*pairs))
                    versus[label(w)] = {**d, "holds": d["ci95"][1] >= 0, "seeds": len(pairs)}
            out[key] = versus
        if fronts[True]:
            cov = [np.mean([pts[i]["coverage"]["mean"] for pts in fronts[True]])
                   for i in range(len(EVAL))]
            out["coverage_span_filtered"] = [float(min(cov)), float(max(cov))]
            crash = [rate(sum(pts[i]["crash_rate"]["events"] for pts in fronts[True]),
                          sum(pts[i]["crash_rate"]["trials"] for pts in fronts[True]))
                     for i in range(len(EVAL))]
            worst = int(np.argmax([c["mean"] for c in crash]))
            out["worst_crash_filtered"] = {"at": label(EVAL[worst]), **crash[worst]}
            i = EVAL.index(CONTRASTS["time first"])
            times = [pts[i]["time_to_target_s"]["mean"] for pts in fronts[True]
                     if pts[i].get("time_to_target_s")]
            out["time_first_time_to_target_filtered"] = float(np.mean(times)) if times else None
            out["goals"] = _goals(out, safe)
        return out

    # ----------------------------------------------------------------------------- Markdown
    def _front_md(self, ctx, rows, safe) -> str:
        cols = [("coverage", ".1%"), ("crash_rate", ".2%"), ("time_to_target_s", ".1f"),
                ("path_length_m", ".0f")]
        md = [f"The attainable front: one fixed-weight policy per ω ({ctx.steps:,} env steps "
              f"each), flown on {ctx.episodes} held-out scenarios per seed bare and through the "
              "filter; objective returns and other means: mean and 95% t-interval over seeds; "
              "crashes: the seeds' UAV flights pooled, exact interval\n",
              "| ω (time, safety, coverage) | trained | seeds | J_time | J_safety | J_coverage "
              "| coverage | crashed | time to target s | path m | filtered: coverage | "
              "crashed | time to target s |", "|---" * 13 + "|"]
        for (w, v), r in rows.items():
            b, f = r["bare"], r["filtered"] or {}
            md.append(f"| {label(w)} | {v or 'bare'} | "
                      f"{r['seeds']} | "
                      + " | ".join(rp.fmt(b.get(f"r_{o}"), "+.3f") for o in OBJECTIVES) + " | "
                      + " | ".join(rp.fmt(b.get(k), s) for k, s in cols) + " | "
                      + " | ".join(rp.fmt(f.get(k), s) for k, s in cols[:3]) + " |")
        if safe["coverage"]:
            lo, hi = safe["coverage"]
            md += ["", f"Safe fixed policies (at most {SAFE_BARE:.0%} of UAVs crashed bare, or "
                       f"{SAFE_FILTERED:.1%} through the filter): {len(safe['members'])} "
                       f"flights; their coverage spans {lo:.1%} to {hi:.1%}"
                       + (", {:.1%} to {:.1%} for those that fly (ω weighs time or "
                          "coverage)".format(*safe["coverage_flying"])
                          if safe.get("coverage_flying") else "")
                       + (f", the fastest reaches its target in {safe['fastest_s']:.1f} s."
                          if safe["fastest_s"] is not None else "; none reaches its target.")]
        return "\n".join(md)

    def _methods_md(self, per_method) -> str:
        md = ["Weight-conditioned methods at the env steps of one fixed policy\n",
              "| method | seeds | return ≥ fixed at (ω of the fixed set): bare, through the "
              "filter | coverage span "
              "through the filter | of the safe range | of the flying safe range | time to "
              "target at time first s | worst crash rate through the filter |",
              "|---|---|---|---|---|---|---|---|"]
        for m, r in per_method.items():
            if not r.get("seeds"):
                md.append(f"| {m} | 0 | - | - | - | - | - | - |")
                continue
            held = ", ".join(
                f"{sum(v['holds'] for v in r.get(k, {}).values())} of {len(r.get(k, {}))}"
                for k in ("return_minus_fixed", "return_minus_fixed_filtered"))
            g = r.get("goals", {})
            span = r.get("coverage_span_filtered")
            worst = r.get("worst_crash_filtered")
            md.append(f"| {m} | {r['seeds']} | {held} | "
                      + (f"{span[0]:.1%} to {span[1]:.1%}" if span else "-") + " | "
                      + " | ".join(f"{g[k]:.0%}" if g.get(k) is not None else "-"
                                   for k in ("coverage_share", "coverage_share_flying"))
                      + " | "
                      + (f"{r['time_first_time_to_target_filtered']:.1f}"
                         if r.get("time_first_time_to_target_filtered") else "-") + " | "
                      + (f"{rp.fmt(worst, '.2%')} at {worst['at']}" if worst else "-") + " |")
        for m, r in per_method.items():
            bare, filt = r.get("return_minus_fixed"), r.get("return_minus_fixed_filtered") or {}
            if bare:
                md += ["", f"{m}: ω-weighted return minus the fixed policy's, paired by seed, "
                           "both flown bare and both through the filter\n",
                       "| ω | bare | holds (interval not below 0) | through the filter | holds |",
                       "|---|---|---|---|---|"]
                md += [f"| {w} | {rp.fmt(d, '+.3f')} | {'yes' if d['holds'] else 'no'} | "
                       + (f"{rp.fmt(filt[w], '+.3f')} | {'yes' if filt[w]['holds'] else 'no'}"
                          if w in filt else "- | -") + " |"
                       for w, d in bare.items()]
        return "\n".join(md)

    # ------------------------------------------------------------------------------ figures
    def _figures(self, ctx, records, fixed, methods):
        def curves(cells):
            return [records[c.name]["result"]["curve"] for c in cells
                    if c.name in records and "curve" in records[c.name]["result"]]

        panels = {"safety weight 0.25": {}, "safety weight 0.5": {},
                  "safety weight 0.75-1": {}, "no safety weight, filter in training": {},
                  f"γ = {DISCOUNT}": {}}
        for (w, v), cells in fixed.items():
            panel = v if v else list(panels)[0] if w[1] < 0.5 else \
                list(panels)[1] if w[1] < 0.75 else list(panels)[2]
            panel = list(panels)[3] if v == "filter in training" else panel
            panels[panel][label(w)] = curves(cells)
        panels["conditioned"] = {m: curves(cells) for m, cells in methods.items()}
        panels = {k: v for k, v in panels.items() if any(v.values())}
        if panels:
            rp.plot_curves(panels, [("return", "return (its ω)"), ("coverage", "coverage"),
                                    ("crash_rate", "UAVs crashed")],
                           ctx.report_dir / "trade-off-curves.png",
                           "Fixed-weight and conditioned policies (training curves)")
        markers = {"": "o", "filter in training": "s", f"γ = {DISCOUNT}": "^"}
        series = {f"fixed ω ({v or 'trained bare'})": ([], [], m) for v, m in markers.items()}
        for (w, v), cells in fixed.items():
            xs, ys, _ = series[f"fixed ω ({v or 'trained bare'})"]
            for c in cells:
                f = self.filtered(ctx, c)
                if f.name in records and records[f.name]["result"].get("time_to_target_s"):
                    xs.append(records[f.name]["result"]["time_to_target_s"]["mean"])
                    ys.append(records[f.name]["result"]["coverage"]["mean"])
        for m, cells in methods.items():
            xs, ys, _ = series.setdefault(f"{m} (every ω)", ([], [], "."))
            for c in cells:
                f = self.fronts(ctx, c, True)
                for p in records.get(f.name, {}).get("result", {}).get("points", []):
                    if p.get("time_to_target_s"):
                        xs.append(p["time_to_target_s"]["mean"])
                        ys.append(p["coverage"]["mean"])
        rp.plot_points(series, ctx.report_dir / "trade-off-behaviour.png",
                       "time to target (s)", "coverage of the ground",
                       "Through the safety filter: every policy, seed and ω")


BEHAVIOUR = ("return", "r_time", "r_safety", "r_coverage", "coverage", "time_to_target_s",
             "path_length_m", "success_rate", "crash_rate")


def _behaviour(summaries: list[dict]) -> dict:
    """{entry: interval} over seeds' evaluation summaries: rates pooled over their UAV
    flights (exact interval), every other entry the t-interval over the seeds' means."""
    out = {}
    for key in BEHAVIOUR:
        entries = [s.get(key) for s in summaries]
        if entries and all(isinstance(e, dict) and "events" in e for e in entries):
            out[key] = rate(sum(e["events"] for e in entries), sum(e["trials"] for e in entries))
        else:
            out[key] = rp.over_seeds([rp.score(s, key) for s in summaries])
    return out


def _ablation_md(what: str, method: str, other: str, diff: dict) -> str:
    seeds = next(iter(diff.values()))["bare return"]["seeds"]
    cols = [("bare return", "+.3f"), ("filtered return", "+.3f"), ("bare coverage", "+.1%"),
            ("filtered coverage", "+.1%"), ("bare crash_rate", "+.2%")]
    md = [f"{what}: \"{method}\" minus \"{other}\" at each ω, paired by seed ({seeds} "
          "seeds), mean and 95% t-interval\n",
          "| ω | return, bare | return, through the filter | coverage, bare | coverage, "
          "through the filter | crashed, bare |", "|---" * 6 + "|"]
    md += [f"| {w} | " + " | ".join(rp.fmt(d[k], spec) for k, spec in cols) + " |"
           for w, d in diff.items()]
    return "\n".join(md) + "\n"


def _safe_reach(rows: dict) -> dict:
    """The coverage range and the fastest time to target of the safe fixed flights; and the
    coverage range of those that fly (whose ω weighs time or coverage: at safety alone, the
    hover is best, by a return the flight home is barely below, see EXPERIMENTS)."""
    members, coverage, flying, times = [], [], [], []
    for (w, v), r in rows.items():
        for how, limit in (("bare", SAFE_BARE), ("filtered", SAFE_FILTERED)):
            b = r[how]
            if b and b["crash_rate"] and b["crash_rate"]["mean"] <= limit:
                members.append(f"{label(w)} {v or 'trained bare'}, flown {how}")
                coverage.append(b["coverage"]["mean"])
                if w[0] + w[2] > 0:
                    flying.append(b["coverage"]["mean"])
                if b.get("time_to_target_s"):
                    times.append(b["time_to_target_s"]["mean"])
    return {"members": members,
            "coverage": [float(min(coverage)), float(max(coverage))] if coverage else None,
            "coverage_flying": [float(min(flying)), float(max(flying))] if flying else None,
            "fastest_s": float(min(times)) if times else None}


def _share(span: list, reach: list | None) -> float | None:
    """The share of the range `reach` [low, high] that `span` [low, high] covers."""
    if not reach or reach[1] <= reach[0]:
        return None
    return float(max(0.0, min(span[1], reach[1]) - max(span[0], reach[0]))
                 / (reach[1] - reach[0]))


def _goals(result: dict, safe: dict) -> dict:
    """The issue's goals for one method, from its filtered flights and the safe fixed reach."""
    goals = {}
    for key, goal in (("return_minus_fixed", "return_at_least_fixed"),
                      ("return_minus_fixed_filtered", "return_at_least_fixed_filtered")):
        versus = result[key].values()
        goals[goal] = all(v["holds"] for v in versus) if versus else None
    share = _share(result["coverage_span_filtered"], safe["coverage"])
    if share is not None:
        goals["coverage_share"] = share
        goals["coverage_span"] = share >= COVERAGE_SPAN
    flying = _share(result["coverage_span_filtered"], safe.get("coverage_flying"))
    if flying is not None:
        goals["coverage_share_flying"] = flying
    t = result["time_first_time_to_target_filtered"]
    if t is not None and safe["fastest_s"]:
        goals["time_first_within"] = t <= (1 + TIME_WITHIN) * safe["fastest_s"]
    goals["filtered_crashes"] = result["worst_crash_filtered"]["mean"] <= SAFE_FILTERED
    return goals


def _check(records: dict, group: list, cell) -> dict:
    """"return, coverage, crashed" of seed 0 at 1x and of the 2x check cell."""
    def text(summary):
        if summary is None:
            return "-"
        return (f"{rp.score(summary, 'return'):+.3f}, {rp.score(summary, 'coverage'):.1%}, "
                f"{rp.score(summary, 'crash_rate'):.2%}")

    one = records[group[0].name]["result"]["eval"] if group and group[0].name in records \
        else None
    two = records[cell.name]["result"]["eval"] if cell.name in records else None
    return {"1x": text(one), "2x": text(two)}


CORNERS_DRAWN = "ω near the corners as relative importance, a quarter at the corners, 4x steps"
LARGER = "ω near the corners as relative importance, a larger network, 4x steps"
EDGE_ONLY = "ω on the time-safety edge only (a diagnostic), relative importance, 4x steps"
EXPERTS = "ω near the corners as relative importance, an expert per objective, 4x steps"
SPLIT = ("ω near the corners as relative importance, two experts split at coverage weight "
         "0.2, 4x steps")
EPISODES = ("ω near the corners as relative importance, a quarter at the corners, each episode "
            "alike, 4x steps")
GROUPS = ("ω near the corners as relative importance, a quarter at the corners, each largest "
          "weight's episodes as a batch of their own, 4x steps")
APART = ("two policies trained apart: the edge with a little coverage weight below a coverage "
         "weight of 0.175, the corner-drawn method above, 8M steps in all")
HOVER = "ω at the safety corner alone (a member for the hover), 1x steps"
APART_HOVER = ("three policies trained apart: the safety corner's for a safety weight of at "
               "least 0.95, the corner-drawn method for a coverage weight of at least 0.175, "
               "the edge with a little coverage weight for the rest, 9M steps in all")
NO_SCALE = "ω near the corners, 4x steps (ω as given: no objective scale, a diagnostic)"
EDGE_NEAR = ("ω on the time-safety edge and up to 0.1 coverage weight (a diagnostic), "
             "relative importance, 4x steps")


class TradeOffProgressInTime(TradeOff):
    """The same front and methods with the progress term counted in r_time
    (env.progress_in_time): the objectives the trade-off experiment's findings point to.
    With progress in r_safety every safety weight pulls the UAVs home, so no safe fixed policy
    surveys; with it in r_time "safe and coverage first" can be asked for. The discounted
    variants are left out (γ = 0.999 changed nothing there); the methods are the two that
    differ there (uniform ω, ω as relative importance) and three trained 4x as long."""

    name = "trade-off-progress-in-time"
    about = "the trade-off experiment with progress toward the target counted in r_time"
    discounted = []
    # Seed 0's two methods followed ω no better than under progress in r_safety (while the
    # fixed front widened 4x), so the third trains ω as relative importance 4x as long. It
    # followed the coverage weight but learnt neither corner of the front's ends (hovering
    # at safety only, the fastest line at time first), which uniform ω seldom draws: the
    # fourth draws ω near the corners (Dirichlet 0.3), and the fifth also trains through
    # the filter, as the fixed policies without safety weight that reach those ends were.
    # (Listed, and trained seed by seed, from the one that followed ω furthest.) Over three
    # seeds none of them learnt both ends (hover, survey), which one network reading ω as
    # three inputs among a hundred may find hard to tell apart: the last method is the
    # corner-drawn one with ω also scaling and shifting every FC layer's features (FiLM).
    # FiLM changed nothing; what every method missed is one end of the front, the hover at
    # safety only, an exact corner of the simplex that a Dirichlet never draws (any weight
    # on time or coverage pays for flying): the last method draws each corner exactly in a
    # twelfth of its episodes (a quarter at the three corners). It did not learn the hover
    # either (a landed UAV's penalties stop, so flying home safely costs little there); what
    # stays short everywhere is the time first, so the last has twice the width and depth
    # of features (FC 256, LSTM 128), in case one network of the default size cannot hold
    # every ω's behaviour. It changed nothing either, and every method stays slower at time
    # first than the fixed policies near it. The last is a diagnostic of interference: one
    # network for the time-safety edge alone (α, β uniform in [0, 1], no coverage weight),
    # which should fly home as fast as those fixed policies if learning the surveys is what
    # slows the conditioned ones down (by construction it does not survey). It did, so the
    # last method keeps one policy for every ω but gives each objective its own actor and
    # critic, gated by ω (conditioning=experts: a mixture of experts with a fixed gate, so the
    # survey and the flight home need not share parameters). Its time expert flew home no
    # faster (3 seeds: 23.8 s at time only, the one network 21.6 s), though at the gate's 0.1 it
    # alone flies every ω near that corner, so a second diagnostic asks whether a little
    # coverage weight in training is what slows the flight home: the edge-only network with
    # the coverage weight uniform in [0, 0.1] as well. It flew home as fast (3 seeds: 17.8 s at
    # time first): a little coverage weight is not the cause; ω where surveying pays are. An
    # expert per objective still gives the time expert such ω (those where time weighs most
    # include (0.6, 0, 0.4)), so the last method splits the simplex where the diagnostics
    # flew home fast: one expert for a coverage weight below 0.2, one above, nearly hard
    # (expert_temperature 0.03: at time first the home expert has 96.6% of the gate). Its
    # home expert flew home no faster either (3 seeds: 21.5 s), so what couples the time
    # corner to the surveys is not in the parameters but in the batch they share: the last
    # diagnostic drops the one statistic of the batch that weighs one objective against
    # another, the per-objective scale (objective_scale=batch), from the corner-drawn method.
    # It flew home in 20.1 s and surveyed at no ω: half the slowdown is the scale's. In the
    # corner-drawn method's batches (its trained policy, 10 rollouts) the ω with a time weight
    # of at least 0.8 hold 11% of the steps and 15% of the squared advantage, the
    # coverage-first ones 41% and 55% (a survey lasts up to 200 steps, a flight home 35); in
    # the fast edge diagnostic's, 17% and 39%. So the next method weighs each episode alike in
    # the policy loss (loss_weighting=episode; 25% of the squared advantage at time first on
    # the same batches), and the one after gives each largest weight's episodes their own
    # objective scale and normalisation and an equal share of the loss
    # (advantage_groups=largest_weight), as if each had a batch of its own. Neither flew home
    # faster (3 seeds: 23.1 and 24.3 s), so the compositions (`composed`) fly policies trained
    # apart as one: the edge network, which flies home fast, where the coverage weight is
    # below 0.175, the corner-drawn network above (17.8 s at time first), and with a network
    # trained at the safety corner alone for a safety weight of at least 0.95, the hover.
    methods = {"ω near the corners as relative importance, 4x steps, filter in training": [
                   *METHODS["ω near the corners"], "objective_scale=batch",
                   "total_timesteps=4000000", "shield=train"],
               "ω near the corners as relative importance, 4x steps": [
                   *METHODS["ω near the corners"], "objective_scale=batch",
                   "total_timesteps=4000000"],
               "ω as relative importance, 4x steps": [*METHODS["ω as relative importance"],
                                                        "total_timesteps=4000000"],
               **{m: METHODS[m] for m in QUICK_METHODS},
               "ω near the corners as relative importance through FiLM, 4x steps": [
                   *METHODS["ω near the corners"], "objective_scale=batch",
                   "total_timesteps=4000000", "conditioning=film"],
               CORNERS_DRAWN: [*METHODS["ω near the corners"], "objective_scale=batch",
                               "total_timesteps=4000000", "weights_corners=0.25"],
               LARGER: [*METHODS["ω near the corners"], "objective_scale=batch",
                        "total_timesteps=4000000", "fc_size=256", "rnn_size=128"],
               EDGE_ONLY: ["weights=conditioned", "weights_distribution=box",
                           "weights_low=[0,0,0]", "weights_high=[1,1,0]",
                           "objective_scale=batch", "total_timesteps=4000000"],
               EXPERTS: [*METHODS["ω near the corners"], "objective_scale=batch",
                         "total_timesteps=4000000", "conditioning=experts"],
               EDGE_NEAR: ["weights=conditioned", "weights_distribution=box",
                           "weights_low=[0,0,0]", "weights_high=[1,1,0.1]",
                           "objective_scale=batch", "total_timesteps=4000000"],
               SPLIT: [*METHODS["ω near the corners"], "objective_scale=batch",
                       "total_timesteps=4000000", "conditioning=experts",
                       "expert_split=coverage", "expert_split_at=0.2",
                       "expert_temperature=0.03"],
               NO_SCALE: [*METHODS["ω near the corners"], "total_timesteps=4000000"],
               EPISODES: [*METHODS["ω near the corners"], "objective_scale=batch",
                          "total_timesteps=4000000", "weights_corners=0.25",
                          "loss_weighting=episode"],
               GROUPS: [*METHODS["ω near the corners"], "objective_scale=batch",
                        "total_timesteps=4000000", "weights_corners=0.25",
                        "advantage_groups=largest_weight"],
               HOVER: ["weights=conditioned", "weights_distribution=box", "weights_low=[0,1,0]",
                       "weights_high=[0,1,0]"]}
    ablations = {**TradeOff.ablations,
                 "ω through FiLM (conditioning = film)": (
                     "ω near the corners as relative importance through FiLM, 4x steps",
                     "ω near the corners as relative importance, 4x steps"),
                 "the corners drawn (weights_corners = 0.25)": (
                     CORNERS_DRAWN, "ω near the corners as relative importance, 4x steps"),
                 "a larger network (FC 256, LSTM 128 against 128 and 64)": (
                     LARGER, "ω near the corners as relative importance, 4x steps"),
                 "an expert per objective gated by ω (conditioning = experts)": (
                     EXPERTS, "ω near the corners as relative importance, 4x steps"),
                 "a coverage weight up to 0.1 beside the time-safety edge": (
                     EDGE_NEAR, EDGE_ONLY),
                 "two experts split at coverage weight 0.2": (
                     SPLIT, "ω near the corners as relative importance, 4x steps"),
                 "ω as given, no objective scale (objective_scale = none)": (
                     NO_SCALE, "ω near the corners as relative importance, 4x steps"),
                 "each episode alike in the policy loss (loss_weighting = episode)": (
                     EPISODES, CORNERS_DRAWN),
                 "each largest weight's episodes as a batch of their own "
                 "(advantage_groups = largest_weight)": (GROUPS, CORNERS_DRAWN),
                 "the edge network below a coverage weight of 0.175": (APART, CORNERS_DRAWN),
                 "the safety corner's network at a safety weight of at least 0.95": (
                     APART_HOVER, APART)}
    composed = {APART: ("edge-near-below-coverage-0.175", [CORNERS_DRAWN, EDGE_NEAR],
                        [("coverage", 0.175)]),
                APART_HOVER: ("hover-edge-near-corners-drawn", [HOVER, CORNERS_DRAWN, EDGE_NEAR],
                              [("safety", 0.95), ("coverage", 0.175)])}
    quick_methods = QUICK_METHODS[1:]  # --quick: the code paths are the trade-off's own
    check = CHECK[:1]
    objectives = ["env.progress_in_time=true"]

