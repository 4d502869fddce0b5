"""One weight-conditioned policy against one fixed-weight policy per weight vector.

Cells (each trained with the default config otherwise, one seed each):
  fixed-<i>-s<s>   a fixed-weight policy for the i-th ω of the 6-point simplex grid
                   (corners and edge midpoints), --steps env steps;
  cond1x-s<s>      a weights=conditioned policy with as many env steps as ONE of them;
  cond6x-s<s>      a weights=conditioned policy with as many env steps as ALL of them.
Every policy flies the same --episodes evaluation scenarios (same key): a fixed one at its own
ω, a conditioned one at every ω of the 15-point grid (5 per edge, which holds the 6). Per
seed, each approach's points at the 6 ω give a hypervolume (objectives min-max normalised over
every point of every approach and seed, reference point 10% of each range below the worst) and
an expected utility over the 15 ω (conditioned: ω·J(π, ω); fixed set: the best member's ω·J);
the tables give their means and Student-t 95% CIs over seeds, and each approach's wall-clock
training time.

Each finished cell is kept (RUNS/<cell>/ and RUNS/<cell>/cell.json) as soon as it is done; a
rerun skips finished cells and resumes an interrupted one from its last checkpoint, so the grid
can be completed over several invocations. --report writes the tables from the cells that
exist, naming the missing ones.

    python benchmarks/morl.py [--seeds 3] [--steps 500000] [--episodes 1000] [--runs runs/morl]
    python benchmarks/morl.py --report
    python benchmarks/morl.py --from-record benchmarks/results/morl.json   # the committed cells
    python benchmarks/morl.py --quick          # minutes: tiny runs, 2 seeds, same code path
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

from jaxuav import config as jconfig
from jaxuav import pareto, rundir
from jaxuav.front import fly
from jaxuav.envs.uav import UAVEnv
from jaxuav.policy import Policy
from jaxuav.registry import make_env
from jaxuav.stats import mean_ci
from jaxuav.host.session import run
from common import default_out, write_results  # benchmarks/common.py

TRAIN_GRID = pareto.simplex_grid(3)  # the 6 weight vectors with one policy each
EVAL_GRID = pareto.simplex_grid(5)  # 15 vectors, a superset of TRAIN_GRID
EVAL_SEED = 1000


def cells(seeds: int, steps: int, quick: bool) -> dict[str, list[str]]:
    """{cell name: config overrides} (of the default config, or of `smoke` with --quick)."""
    base = ["updates_per_chunk=4", "checkpoint_every=4"] if quick else []
    out = {}
    for s in range(seeds):
        for i, w in enumerate(TRAIN_GRID):
            out[f"fixed-{i}-s{s}"] = base + [f"seed={s}", f"total_timesteps={steps}",
                                             f"env.reward_weights={list(map(float, w))}"]
        for name, mult in (("cond1x", 1), ("cond6x", len(TRAIN_GRID))):
            out[f"{name}-s{s}"] = base + [f"seed={s}", f"total_timesteps={steps * mult}",
                                          "weights=conditioned"]
    return out


def run_cell(name: str, config: jconfig.Config, runs: Path, episodes: int) -> dict:
    """Train (or resume) and evaluate one cell; returns and keeps its record."""
    run_dir, record_path = runs / name, runs / name / "cell.json"
    if record_path.exists():
        record = json.loads(record_path.read_text())
        if jconfig.from_dict(record["config"]) != config:
            raise SystemExit(f"{record_path}: made with another config than this grid's "
                             f"(remove it or use another --runs)")
        return record
    resume = (run_dir / "config.json").exists()
    if resume and jconfig.from_dict(json.loads((run_dir / "config.json").read_text())) != config:
        raise SystemExit(f"{run_dir}: an interrupted cell with another config than this grid's")
    t0 = time.perf_counter()
    code = run(config, run_dir, resume=resume, progress=False)
    if code != 0:
        raise SystemExit(f"{name}: training exited with code {code}; rerun to resume it")
    train_s = time.perf_counter() - t0
    policy = Policy.load(run_dir)
    env, params = make_env(config), config.env_params()
    grid = EVAL_GRID if policy.conditioned else np.asarray(policy.weights())[None]
    t0 = time.perf_counter()
    points = fly(policy, env, params, grid, jax.random.key(EVAL_SEED), episodes)
    record = {"name": name, "config": config.to_dict(), "train_s": train_s,
              "resumed": resume, "eval_s": time.perf_counter() - t0, "episodes": episodes,
              "points": points}
    rundir.write_json(record_path, record)
    return record


def _at(points: list[dict], grid: np.ndarray) -> np.ndarray:
    """Objective vectors (len(grid), R) of the points flown at each ω of grid."""
    by_w = {tuple(np.round(p["weights"], 6)): p["objectives"] for p in points}
    return np.array([by_w[tuple(np.round(w, 6))] for w in grid])


def report(records: dict[str, dict], all_cells: dict, seeds: int) -> dict:
    """Per approach: hypervolume, expected utility and training time, mean and CI over seeds."""
    sets = {}  # approach -> seed -> (points at TRAIN_GRID (6, R), EU, train_s)
    for s in range(seeds):
        fixed = [records.get(f"fixed-{i}-s{s}") for i in range(len(TRAIN_GRID))]
        if all(fixed):
            J = np.array([r["points"][0]["objectives"] for r in fixed])
            sets.setdefault("fixed (one policy per ω)", {})[s] = (
                J, pareto.set_expected_utility(EVAL_GRID, J), sum(r["train_s"] for r in fixed))
        for name, label in (("cond1x", "conditioned, steps of one"),
                            ("cond6x", "conditioned, steps of all")):
            r = records.get(f"{name}-s{s}")
            if r:
                J15 = _at(r["points"], EVAL_GRID)
                sets.setdefault(label, {})[s] = (_at(r["points"], TRAIN_GRID),
                                                 pareto.expected_utility(EVAL_GRID, J15),
                                                 r["train_s"])
    every = [J for per_seed in sets.values() for J, _, _ in per_seed.values()]
    norm = pareto.Normalisation.of(*every) if every else None
    table = {}
    for label, per_seed in sets.items():
        hv = [pareto.hypervolume(J, norm) for J, _, _ in per_seed.values()]
        table[label] = {"seeds": sorted(per_seed), "hypervolume": mean_ci(hv),
                        "expected_utility": mean_ci([eu for _, eu, _ in per_seed.values()]),
                        "train_s": mean_ci([t for _, _, t in per_seed.values()]),
                        "hypervolume_per_seed": hv}
    fixed = sets.get("fixed (one policy per ω)", {})
    for label, per_seed in sets.items():
        common = sorted(set(per_seed) & set(fixed))
        if label.startswith("conditioned") and common:
            table[label]["hypervolume_ratio_to_fixed"] = mean_ci(
                [pareto.hypervolume(per_seed[s][0], norm) / pareto.hypervolume(fixed[s][0], norm)
                 for s in common])
    return {"table": table, "missing": sorted(set(all_cells) - set(records)),
            "normalisation": None if norm is None else {
                "lower": norm.lower.tolist(), "upper": norm.upper.tolist(),
                "margin": norm.margin}}


MARGINS = (0.1, 0.5, 1.0)  # hypervolume reference points: this share of each range below
MOST_CRASHED = 0.5  # "without the crashers": fixed policies that crash more than this share


def robustness(records: dict[str, dict], seeds: int) -> dict:
    """Whether the conditioned policy's lead holds at every free choice: the hypervolume ratio
    to the fixed set (steps of all) at each reference-point margin, under two normalisations
    (min-max over every point; over the points of policies that crash at most MOST_CRASHED of
    their UAVs, leaving out the fixed policies that lean on crashing); and the expected utility
    paired by seed and by ω (conditioned ω.J(π, ω) minus the fixed set's best member's)."""
    per_seed = {}
    for s in range(seeds):
        fixed = [records.get(f"fixed-{i}-s{s}") for i in range(len(TRAIN_GRID))]
        cond = records.get(f"cond6x-s{s}")
        if all(fixed) and cond:
            per_seed[s] = ([r["points"][0] for r in fixed], cond["points"])
    if not per_seed:
        return {}
    def objectives(points):
        return np.array([p["objectives"] for p in points])

    def at_train_grid(points):
        by_w = {tuple(np.round(p["weights"], 6)): p for p in points}
        return [by_w[tuple(np.round(w, 6))] for w in TRAIN_GRID]

    everything = [pt for f, c in per_seed.values() for pt in f + at_train_grid(c)]
    bounds = {"every point": everything,
              f"crashing at most {MOST_CRASHED:.0%}": [
                  pt for pt in everything if pt["crash_rate"]["mean"] <= MOST_CRASHED]}
    hv = {}
    for norm_name, pts in bounds.items():
        for margin in MARGINS:
            norm = pareto.Normalisation.of(objectives(pts), margin=margin)
            ratios = [pareto.hypervolume(objectives(at_train_grid(c)), norm)
                      / pareto.hypervolume(objectives(f), norm) for f, c in per_seed.values()]
            hv[f"{norm_name}, margin {margin:g}"] = {
                **mean_ci(ratios), "per_seed": ratios,
                "seeds_above_1": int(sum(r > 1 for r in ratios)),
                "left_out": sorted({f"{pt['weights']}" for pt in everything if pt not in pts})}
    by_omega, seed_diffs = [], []
    for f, c in per_seed.values():
        Jf = objectives(f)
        Jc = _at(c, EVAL_GRID)
        d = [float(w @ jc - np.max(Jf @ w)) for w, jc in zip(EVAL_GRID, Jc)]
        by_omega.extend(d)
        seed_diffs.append(float(np.mean(d)))
    return {"hypervolume_ratio": hv,
            "expected_utility_difference": {
                "paired_by_seed": mean_ci(seed_diffs), "per_seed": seed_diffs,
                "omega_seed_pairs": len(by_omega),
                "conditioned_higher": int(sum(d > 0 for d in by_omega))}}


def format_robustness(rob: dict) -> str:
    if not rob:
        return ""
    rows = ["| normalisation, reference point | HV conditioned (steps of all) / fixed set | "
            "per seed | seeds above 100% |", "|---|---|---|---|"]
    for label, r in rob["hypervolume_ratio"].items():
        rows.append(f"| {label} | {r['mean']:.1%} [{r['ci95'][0]:.1%}, {r['ci95'][1]:.1%}] | "
                    f"{', '.join(f'{x:.1%}' for x in r['per_seed'])} | "
                    f"{r['seeds_above_1']} of {len(r['per_seed'])} |")
    eu = rob["expected_utility_difference"]
    d = eu["paired_by_seed"]
    rows.append(f"\nexpected utility, conditioned minus fixed set, paired by seed: "
                f"{d['mean']:+.4f} [{d['ci95'][0]:+.4f}, {d['ci95'][1]:+.4f}] "
                f"({len(eu['per_seed'])} seeds); higher at {eu['conditioned_higher']} of "
                f"{eu['omega_seed_pairs']} (ω, seed) pairs")
    return "\n".join(rows)


def format_report(rep: dict) -> str:
    rows = ["| approach | seeds | hypervolume (6 ω) | HV / fixed set | expected utility "
            "(15 ω) | training wall s per seed |", "|---|---|---|---|---|---|"]

    def ci(d, fmt):
        return f"{d['mean']:{fmt}} [{d['ci95'][0]:{fmt}}, {d['ci95'][1]:{fmt}}]"

    for label, r in rep["table"].items():
        ratio = r.get("hypervolume_ratio_to_fixed")
        rows.append(f"| {label} | {len(r['seeds'])} | {ci(r['hypervolume'], '.4f')} | "
                    f"{ci(ratio, '.1%') if ratio else '-'} | "
                    f"{ci(r['expected_utility'], '+.4f')} | {ci(r['train_s'], '.0f')} |")
    if rep["missing"]:
        rows.append(f"\nmissing cells ({len(rep['missing'])}): {', '.join(rep['missing'])}")
    return "\n".join(rows)


def figure(records: dict, seed: int, path_2d: Path, path_3d: Path) -> None:
    sets = {}
    fixed = [records.get(f"fixed-{i}-s{seed}") for i in range(len(TRAIN_GRID))]
    if all(fixed):
        sets["fixed, one policy per ω (6)"] = np.array([r["points"][0]["objectives"]
                                                       for r in fixed])
    for name, label in (("cond1x", "conditioned, steps of one"),
                        ("cond6x", "conditioned, steps of all")):
        if f"{name}-s{seed}" in records:
            sets[f"{label} (15 ω)"] = _at(records[f"{name}-s{seed}"]["points"], EVAL_GRID)
    if sets:
        pareto.plot_front(sets, path_2d, path_3d, UAVEnv.reward_components,
                          title=f"Objective returns at each ω, training seed {seed}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=500_000, help="env steps per fixed policy")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--runs", default="runs/morl", help="where the cells' runs are kept")
    ap.add_argument("--out", help="results JSON (default benchmarks/results/morl.json)")
    ap.add_argument("--figure", help="2D front of seed 0 (default docs/pareto_front.png; "
                                     "with --quick, in the runs folder)")
    ap.add_argument("--quick", action="store_true", help="tiny runs, 2 seeds")
    ap.add_argument("--report", action="store_true", help="tables from the finished cells")
    ap.add_argument("--from-record", help="tables from a results JSON's cells (e.g. the "
                                          "committed benchmarks/results/morl.json): no runs")
    args = ap.parse_args()
    if args.quick:
        args.seeds, args.steps, args.episodes = 2, 2048, 50
        args.runs = args.runs if args.runs != "runs/morl" else "runs/morl-quick"
    runs = Path(args.runs)
    grid = cells(args.seeds, args.steps, args.quick)
    records, recorded = {}, None
    if args.from_record:
        recorded = json.loads(Path(args.from_record).read_text())
        records = {n: r for n, r in recorded["cells"].items() if n in grid}
        grid_left = {}
    else:
        grid_left = grid
    start, done_now = time.perf_counter(), 0
    for k, (name, overrides) in enumerate(grid_left.items()):
        if args.report:
            path = runs / name / "cell.json"
            if path.exists():
                records[name] = json.loads(path.read_text())
            continue
        fresh = not (runs / name / "cell.json").exists()
        config = jconfig.load("smoke" if args.quick else None, overrides)
        records[name] = run_cell(name, config, runs, args.episodes)
        done_now += fresh
        left = len(grid) - k - 1
        eta = (time.perf_counter() - start) / max(done_now, 1) * left if done_now else 0
        print(f"[{k + 1}/{len(grid)}] {name}: trained in {records[name]['train_s']:.0f} s, "
              f"evaluated in {records[name]['eval_s']:.0f} s; about {eta / 60:.0f} min left",
              flush=True)
    rep = report(records, grid, args.seeds)
    rep["robustness"] = robustness(records, args.seeds)
    print(format_report(rep))
    print(format_robustness(rep["robustness"]))
    figure_2d = Path(args.figure or (runs / "pareto_front.png" if args.quick
                                     else "docs/pareto_front.png"))
    figure(records, 0, figure_2d, figure_2d.with_name(figure_2d.stem + "_3d.png"))
    out = args.out or default_out(__file__, "morl-quick.json" if args.quick else "morl.json")
    trained_on = recorded.get("trained_on", recorded["machine"]) if args.from_record else None
    write_results(out, {"command": vars(args), "trained_on": trained_on,
                        "steps_per_fixed_policy": args.steps,
                        "train_grid": TRAIN_GRID.tolist(), "eval_grid": EVAL_GRID.tolist(),
                        "eval_seed": EVAL_SEED, **rep,
                        "cells": {n: {k: v for k, v in r.items() if k != "config"}
                                  for n, r in records.items()}})
    Path(out).with_suffix(".md").write_text(format_report(rep) + "\n\n"
                                            + format_robustness(rep["robustness"]) + "\n")


if __name__ == "__main__":
    main()
