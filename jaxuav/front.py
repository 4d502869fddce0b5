"""The Pareto front of a weight-conditioned policy: fly it at a grid of reward weights ω.

At each ω the policy flies the same evaluation scenarios (same key) with its reward weighted
by ω; the objective vector J(π, ω) (R,) is the mean episode return of each unweighted reward
component of the env (the UAV world's: time, safety, coverage). One compiled rollout serves the whole grid: ω and the
policy's parameters are data of that program, never constants. (Vmapping over ω as well
would not pay on a CPU, where 1,000 episodes already fill the cores; the loop is over ω.)

`evaluate_front` writes, for `python -m jaxuav.evaluate RUN_DIR --weights-grid K`:
  front.json: per ω the mean and 95% CI (over episodes) of each objective, the return,
      success, crashes and coverage; per policy set the non-dominated points, the hypervolume
      (objectives min-max normalised over every set shown, reference point 10% of each range
      below the worst point; see `jaxuav.pareto`) and the expected utility;
  front.md: the same as tables, and the behaviour table: per ω what the UAVs did (coverage,
      time to target, crashes, path length), bare and, where a safety filter fits the env,
      through it (the filter settings of the run); front_2d.png, front_3d.png: the fronts (for
      an env of three objectives, as the UAV world's); contrasts.png (an env with a
      side-by-side viewer, as the UAV world's): one scenario flown at one ω per objective put
      first (`contrasts`), through the filter where one fits.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxuav import pareto, registry, rundir
from jaxuav.env.conditioning import check_weights
from jaxuav.evaluation.summary import summarise
from jaxuav.policy import Policy

# Entries of an env's report that a front's points keep besides the objectives, where present.
HEADLINES = ("return", "success_rate", "crash_rate", "coverage", "time_to_target_s",
             "path_length_m")
FIRST = 0.8  # a contrast's weight on the objective it puts first (the rest share the others)


def parse_grid(text: str | int, size: int) -> np.ndarray:
    """`--weights-grid`: K (points per simplex edge) or 'a,b,c;d,e,f' -> (P, size) weights,
    size the env's number of reward components."""
    text = str(text).strip()
    if text.isdigit():
        return pareto.simplex_grid(int(text), size)
    rows = [r for r in text.split(";") if r.strip()]
    if not rows or not all("," in r for r in rows):
        raise ValueError(f"--weights-grid: expected K (points per simplex edge, an integer "
                         f">= 2) or weight vectors 'a,b,c;d,e,f', got {text!r}")
    return np.stack([check_weights(r, size, "--weights-grid")[0] for r in rows])


def fly(policy, env, params, grid: np.ndarray, key: jax.Array, episodes: int,
        shielded: bool = False) -> list[dict]:
    """The policy (mean action) at every ω of `grid` (P, R) on the same scenarios: one point
    per ω with its objectives (R,) and the evaluation summary; shielded: through the env's
    safety filter (with the run's filter settings; the point then holds "shield", how often
    it acted). A fixed-weight policy is flown at its own ω (give a grid of that one vector)."""
    objectives = env.reward_components
    report = registry.spec(policy.config.env.id).report
    flown = policy.shielded_env(env) if shielded else env
    points = []
    for w in grid:
        w = policy.weights(jnp.asarray(w, jnp.float32) if policy.conditioned else w)
        stats = policy.rollout(env, params, key, episodes, weights=w, shielded=shielded)
        summary = summarise(stats, flown, params, report)
        weights = np.asarray(w, np.float64)
        points.append({"weights": (weights / weights.sum()).tolist(),
                       "objectives": [summary[f"r_{o}"]["mean"] for o in objectives],
                       **{k: summary[k] for k in (*(f"r_{o}" for o in objectives), *HEADLINES)
                          if k in summary},
                       **({"shield": policy.shield.rates(stats)} if shielded else {})})
    return points


def contrasts(objectives: tuple[str, ...]) -> dict[str, np.ndarray]:
    """{"<objective> first": ω}: one weight vector per objective, FIRST on it and the rest
    shared by the others (the UAV world's: time first (0.8, 0.1, 0.1), safety first, coverage
    first), the contrasting priorities an operator would try."""
    n = len(objectives)
    out = {}
    for i, name in enumerate(objectives):
        w = np.full(n, (1.0 - FIRST) / max(n - 1, 1), np.float32)
        w[i] = FIRST if n > 1 else 1.0
        out[f"{name} first"] = w
    return out


def draw_contrasts(policy, env, params, key: jax.Array, path: Path, shielded: bool) -> Path:
    """One scenario (that of `key`) flown at each of `contrasts`, drawn side by side by the
    env's viewer (`EnvSpec.side_by_side`)."""
    spec = registry.spec(policy.config.env.id)
    episodes = []
    for label, w in contrasts(env.reward_components).items():
        traj, state = policy.episode(env, params, key,
                                     weights=jnp.asarray(w), shielded=shielded)
        episodes.append((traj, state, f"{label}: ω = ({', '.join(f'{x:.1f}' for x in w)})"))
    how = "through the safety filter" if shielded else "bare"
    return registry.load_member(spec.side_by_side)(
        episodes, params, path, f"One scenario at three priorities, the same policy ({how})")


def measures(sets: dict[str, list[dict]], grid: np.ndarray,
             norm: pareto.Normalisation | None = None) -> dict:
    """Per set of points: non-dominated mask, hypervolume and expected utilities.

    "expected_utility": mean over the set's own points of ω·J(π, ω) (a conditioned policy
    scored at the weights it was asked for); "set_expected_utility": mean over `grid` of the
    best ω·J of any point of the set (a user choosing the best member for each ω)."""
    objectives = {name: np.array([p["objectives"] for p in pts]) for name, pts in sets.items()}
    norm = norm or pareto.Normalisation.of(*objectives.values())
    out = {}
    for name, pts in sets.items():
        J, W = objectives[name], np.array([p["weights"] for p in pts])
        out[name] = {"nondominated": pareto.nondominated(J).tolist(),
                     "hypervolume": pareto.hypervolume(J, norm),
                     "expected_utility": pareto.expected_utility(W, J),
                     "set_expected_utility": pareto.set_expected_utility(grid, J)}
    return out | {"normalisation": {"lower": norm.lower.tolist(), "upper": norm.upper.tolist(),
                                    "margin": norm.margin}}


def evaluate_front(run_dir, grid: np.ndarray | str | int, episodes: int = 1000,
                   seed: int = 1000, compare: list = (), out: str | Path | None = None,
                   step: int | None = None, seed_index: int = 0,
                   pictures: bool = True) -> dict:
    """Fly a conditioned run at every ω of `grid` ((P, R) weights, or the text of
    `--weights-grid`), and each run of `compare` at its own weights (a fixed run) or at the
    grid (a conditioned one), on the same scenarios, bare and (where a safety filter fits the
    env) through the filter; write front.json, front.md and the figures to `out` (default
    RUN_DIR/eval/pareto). The front's measures are of the bare flights (the policies as
    trained); "filtered" holds the flights through the filter, as they would be deployed."""
    policy = Policy.open(run_dir, seed_index, step)
    if not policy.conditioned:
        raise ValueError(f"--weights-grid: {run_dir} was trained with fixed weights, so it has "
                         f"one point; pass a weights=conditioned run, and this one with "
                         f"--compare")
    env, params = registry.make_from(policy.config.env)
    objectives = env.reward_components
    if not isinstance(grid, np.ndarray):
        grid = parse_grid(grid, len(objectives))
    key = jax.random.key(seed)
    runs = [("conditioned", policy, params, grid)]
    for other_dir in compare:
        other = Policy.open(other_dir)
        _check_same_scenarios(policy.config, other.config, other_dir)
        own = grid if other.conditioned else np.asarray(other.weights())[None]
        # Its own params (the same scenarios, checked above): a fixed run's return is then
        # weighted by the weights it was trained for.
        runs.append(("fixed" if not other.conditioned else str(other_dir), other,
                     other.config.env_params(), own))
    sets, filtered = {}, {}
    for name, flown, flown_params, at in runs:
        sets.setdefault(name, []).extend(fly(flown, env, flown_params, at, key, episodes))
        if flown.shield is not None:
            filtered.setdefault(name, []).extend(
                fly(flown, env, flown_params, at, key, episodes, shielded=True))
    front = {"run_dir": str(run_dir), "checkpoint": policy.step, "episodes": episodes,
             "seed": seed, "compare": [str(c) for c in compare], "objectives": objectives,
             "grid": np.asarray(grid).tolist(), "sets": sets, "filtered": filtered,
             "measures": measures(sets, np.asarray(grid))}
    out = Path(out) if out is not None else Path(run_dir) / "eval" / "pareto"
    out.mkdir(parents=True, exist_ok=True)
    rundir.write_json(out / "front.json", front)
    rundir.write_atomic(out / "front.md", format_front(front))
    if len(objectives) == 3:  # the figures draw three objectives (the UAV world's)
        pareto.plot_front({name: np.array([p["objectives"] for p in pts])
                           for name, pts in sets.items()}, out / "front_2d.png",
                          out / "front_3d.png", objectives, title=f"Pareto front of {run_dir}")
    if pictures and registry.spec(policy.config.env.id).side_by_side is not None:
        draw_contrasts(policy, env, params, key, out / "contrasts.png",
                       shielded=policy.shield is not None)
    return front


def _check_same_scenarios(config, other, other_dir) -> None:
    same_env = registry.make_env(config) == registry.make_env(other)
    mine = {k: v for k, v in config.env.params.items() if k != "reward_weights"}
    theirs = {k: v for k, v in other.env.params.items() if k != "reward_weights"}
    if not same_env or mine != theirs:
        raise ValueError(f"--compare: {other_dir} was trained on another env (shapes or "
                         f"params besides reward_weights differ); fronts are compared on "
                         f"the same scenarios only")


def format_front(front: dict) -> str:
    """Markdown: one row per point, then the measures of each set."""
    objectives = front["objectives"]
    first = next(iter(front["sets"].values()))[0]
    extra = [k for k in ("coverage",) if k in first]
    rows = [f"| set | ω ({', '.join(objectives)}) | "
            + " | ".join(f"J_{o}" for o in objectives)
            + " | return | at goal | crashed | " + "".join(f"{k} | " for k in extra)
            + "non-dominated |", "|---" * (6 + len(objectives) + len(extra)) + "|"]
    m = front["measures"]
    for name, pts in front["sets"].items():
        for p, nd in zip(pts, m[name]["nondominated"]):
            w = ", ".join(f"{x:.2f}" for x in p["weights"])
            rows.append(f"| {name} | ({w}) | " + " | ".join(
                f"{p[f'r_{o}']['mean']:+.3f}" for o in objectives)
                + f" | {p['return']['mean']:+.3f} | {p['success_rate']['mean']:.1%} | "
                  f"{p['crash_rate']['mean']:.1%} | "
                + "".join(f"{p[k]['mean']:.1%} | " for k in extra)
                + f"{'yes' if nd else 'no'} |")
    rows += ["", "| set | points | hypervolume | expected utility (own ω) | "
                 "expected utility (best member per grid ω) |", "|---|---|---|---|---|"]
    for name, pts in front["sets"].items():
        rows.append(f"| {name} | {len(pts)} | {m[name]['hypervolume']:.4f} | "
                    f"{m[name]['expected_utility']:+.4f} | "
                    f"{m[name]['set_expected_utility']:+.4f} |")
    n = m["normalisation"]
    rows += ["", f"Hypervolume of min-max normalised objectives (lower {n['lower']}, upper "
                 f"{n['upper']}), reference point {-n['margin']} in each.", "",
             format_behaviour(front)]
    return "\n".join(rows) + "\n"


BEHAVIOUR = (("coverage", "coverage", ".1%"), ("time_to_target_s", "time to target s", ".1f"),
             ("crash_rate", "crashed", ".1%"), ("success_rate", "at target", ".1%"),
             ("path_length_m", "path m", ".0f"))


def format_behaviour(front: dict) -> str:
    """Markdown: what the UAVs did at each ω (the entries of BEHAVIOUR that the env reports),
    bare and through the safety filter (with how often it acted)."""
    flights = {"bare": front["sets"], "through the filter": front.get("filtered", {})}
    first = next(iter(front["sets"].values()))[0]
    columns = [c for c in BEHAVIOUR if c[0] in first]
    rows = ["What the UAVs did at each ω (means over episodes; rates over UAV flights)\n",
            "| set | flown | ω | " + " | ".join(c[1] for c in columns) + " | filter acted |",
            "|---" * (4 + len(columns)) + "|"]
    for how, sets in flights.items():
        for name, pts in sets.items():
            for p in pts:
                w = ", ".join(f"{x:.2f}" for x in p["weights"])
                cells = [format(p[k]["mean"], fmt) if p.get(k) else "-"
                         for k, _, fmt in columns]
                acted = f"{p['shield']['intervention_rate']:.1%}" if "shield" in p else "-"
                rows.append(f"| {name} | {how} | ({w}) | " + " | ".join(cells)
                            + f" | {acted} |")
    return "\n".join(rows)
