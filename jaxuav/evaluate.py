"""Evaluate a trained run: `python -m jaxuav.evaluate RUN_DIR`.

Reloads the run's own config and checkpoint (never the current defaults), rolls out N episodes
with the policy's mean action and with sampled actions, and the same scenarios (same keys)
with the env's non-learning planners (`EnvSpec.planners`; the UAV world's reference
controller) and random actions; where a safety filter fits the env, the policy and each planner
also fly through it. Writes RUN_DIR/eval/metrics.json, prints a summary table, and where the
env has a viewer (`EnvSpec.viewer`), pictures of a few episodes (the UAV world's: PNGs, an
animation of the first, an interactive 3D replay and waypoint CSVs).

`--sim crazyflow` (UAV worlds; the extra `jaxuav[crazyflow]`) also flies the policy, bare and
through the filter, and the planners on the same scenarios in `jaxuav.envs.crazyflow`, whose
UAVs are crazyflow's quadrotor models (`--vehicle`, `--dynamics`): rows "crazyflow_<name>",
beside the point-mass rows, with crash causes of the vehicle (flip, envelope, nonfinite) and its
tracking error.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import jax
import numpy as np

from jaxuav import registry, rundir
from jaxuav.baselines import random_policy
from jaxuav.commands import non_negative_int, positive_int
from jaxuav.config import ConfigError, override
from jaxuav.envs import crazyflow
from jaxuav.envs.uav import UAVEnv
from jaxuav.evaluation import rollout_episode, rollout_stats
from jaxuav.evaluation.summary import summarise
from jaxuav.front import evaluate_front, format_front
from jaxuav.policy import Policy, PolicyLoadError
from jaxuav.stats import counts_of, paired, paired_counts


@dataclasses.dataclass
class EvaluationReport:
    """What `evaluate` measured; `to_dict()` is RUN_DIR/eval/metrics.json.

    results: {policy name: {metric: {"mean", "ci95": [lo, hi], ...} or a number}} (rates with
    their "events" and "trials", `jaxuav.evaluation.summary`; "return_minus_<baseline>" and
    "crashes_vs_<baseline>" paired by scenario, `jaxuav.stats`) for policy_mean,
    policy_stochastic, each of the env's planners (e.g. reference) and random, all flown on the
    same scenarios; where a safety filter fits the env, also policy_mean_shielded and
    <planner>_shielded, whose rows hold "shield": how often the filter acted.
    """

    run_dir: str
    checkpoint: int | None  # None: a saved policy file that does not say
    episodes: int
    seed: int  # of the evaluation scenarios
    seed_index: int
    trained_seed: int
    out: str
    env: str  # the env id
    num_uavs: int  # agents flown
    trained_num_uavs: int
    overrides: list
    results: dict
    weights: list  # the reward weights (one per reward component) every return is weighted by
    trained_weights: str  # "fixed" or "conditioned"
    shield: str  # the run's shield setting ("off", "eval", "train")
    baseline: str  # the planner every return difference is taken against (in its own world)
    sim: str = "point-mass"  # the worlds flown: "point-mass", or also "crazyflow"
    vehicle: dict | None = None  # with --sim crazyflow: its vehicle, dynamics, mass, thrust

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def evaluate(run_dir: str | Path, episodes: int = 1000, step: int | None = None,
             num_uavs: int | None = None, overrides: list[str] = (), seed: int = 1000,
             pictures: bool = True, seed_index: int = 0, out: str | Path | None = None,
             weights=None, sim: str = "point-mass", vehicle: str = "x500",
             dynamics: str = "so_rpy") -> EvaluationReport:
    """Evaluate trained seed `seed_index` of the run and write `out`, by default RUN_DIR/eval/
    (for index 0) or RUN_DIR/eval_seed<index>/.

    weights: the ω (alpha, beta, gamma) to fly a weight-conditioned policy for (text
    "0.2,0.3,0.5" or a sequence; scaled to sum to 1 with a notice); every policy's return is
    weighted by it. A fixed-weight policy refuses any ω but its own.

    sim "crazyflow": also fly the policy (mean action, bare and filtered) and the planners in
    crazyflow's `vehicle` with its `dynamics` model (see `jaxuav.envs.crazyflow`)."""
    run_dir = Path(run_dir)
    if episodes < 1:
        raise ConfigError([f"--episodes: must be >= 1, got {episodes}"])
    if sim not in SIMS:
        raise ConfigError([f"--sim: unknown {sim!r}; allowed: {', '.join(SIMS)}"])
    if sim == "crazyflow" and crazyflow.problems(vehicle, dynamics):
        raise ConfigError([f"--{line}" for line in crazyflow.problems(vehicle, dynamics)])
    policy = Policy.open(run_dir, seed_index, step)
    config = policy.config
    omega = policy.weights(weights)  # a malformed ω is refused before anything is flown
    changed = list(overrides) + (
        [f"env.{registry.spec(config.env.id).agents_key}={num_uavs}"] if num_uavs else [])
    refused = [o.split("=")[0] for o in changed if not o.startswith("env.")]
    if refused:
        raise ConfigError([f"{k}: evaluation changes the env only (env.* keys); the networks "
                           f"and the training are the checkpoint's (train a new run instead)"
                           for k in refused])
    if changed:
        config = override(config, changed)
    spec = registry.spec(config.env.id)
    env, params = registry.make_from(config.env)
    if (env.obs_size, env.action_size) != (policy.spec.obs_size, policy.spec.action_size):
        raise ConfigError([f"{', '.join(o.split('=')[0] for o in changed)}: the policy reads "
                           f"{policy.spec.obs_size} observation numbers and gives "
                           f"{policy.spec.action_size} actions, this env {env.obs_size} and "
                           f"{env.action_size}: the checkpoint's networks depend on them (train "
                           f"a new run instead)"])
    if sim == "crazyflow" and not isinstance(env, UAVEnv):
        raise ConfigError([f"--sim: crazyflow flies the UAV world; {config.env.id} is not one"])
    params = policy.env_params_for(params, omega)
    n = env.num_agents
    hidden = policy.init_hidden(n)
    key = jax.random.key(seed)
    shielded = policy.shielded_env(env) if policy.shield is not None else None
    planners = {name: _with_carry(registry.load_member(ref)(env, params))
                for name, ref in spec.planners.items()}
    # name: (policy_fn, initial carry, env it flies in); each bare row is followed by its
    # row through the safety filter, where one fits the env.
    policies = {}
    bare = [("policy_mean", policy.rollout_fn(True, omega), hidden),
            ("policy_stochastic", policy.rollout_fn(False, omega), hidden),
            *((name, fn, carry) for name, (fn, carry) in planners.items()),
            ("random", random_policy(env.action_size), None)]
    worlds = [("", env, shielded)]
    vehicle_info = None
    if sim == "crazyflow":
        flown = crazyflow.CrazyflowUAVEnv.like(env, vehicle, dynamics, float(params.dt))
        worlds.append(("crazyflow_", flown, policy.shielded_env(flown)
                       if shielded is not None else None))
        vehicle_info = {"vehicle": vehicle, "dynamics": dynamics, "mass_kg": flown.mass,
                        "max_specific_thrust_mps2": flown.max_specific_thrust}
    for prefix, world, world_shielded in worlds:
        for name, fn, carry in bare:
            if prefix and name in ("policy_stochastic", "random"):
                continue  # the vehicle's rows: what would be flown
            policies[prefix + name] = (fn, carry, world, prefix)
            if world_shielded is not None and name not in ("policy_stochastic", "random"):
                policies[f"{prefix}{name}_shielded"] = (fn, carry, world_shielded, prefix)
    baseline = next(iter(planners), "random")
    results, returns, crashes = {}, {}, {}
    for name, (fn, carry, flown, _) in policies.items():
        stats = rollout_stats(flown, fn, key, episodes, params, init_carry=carry)
        results[name] = summarise(stats, flown, params, spec.report)
        if name.endswith("_shielded"):
            results[name]["shield"] = policy.shield.rates(stats)
        returns[name] = np.asarray(stats["return"])
        crashes[name] = counts_of(stats["crashes"], n)
    # Every policy flew the same scenarios (same key), so each is compared with the baseline
    # planner (in the same world) episode by episode: the return's paired difference, and the
    # crashes' exact sign test over the episodes where the two crashed a different number.
    for name, (*_, prefix) in policies.items():
        results[name][f"return_minus_{baseline}"] = paired(returns[name],
                                                           returns[prefix + baseline])
        results[name][f"crashes_vs_{baseline}"] = paired_counts(crashes[name],
                                                                crashes[prefix + baseline])
    out = Path(out) if out is not None else eval_dir(run_dir, seed_index)
    out.mkdir(parents=True, exist_ok=True)
    report = EvaluationReport(
        run_dir=str(run_dir), checkpoint=policy.step, episodes=episodes, seed=seed,
        seed_index=seed_index, trained_seed=config.seed + seed_index, out=str(out),
        env=config.env.id, num_uavs=n, trained_num_uavs=policy.env.num_agents,
        overrides=changed, results=results, weights=np.asarray(omega).tolist(),
        trained_weights=config.weights, shield=config.shield, baseline=baseline, sim=sim,
        vehicle=vehicle_info)
    rundir.write_json(out / "metrics.json", report.to_dict())
    if pictures and spec.viewer is not None:
        # The policy as it is meant to fly: through the filter unless shield=off.
        filtered = config.shield != "off" and shielded is not None
        fn, carry, flown, _ = policies["policy_mean_shielded" if filtered else "policy_mean"]
        label = "learned policy (mean action" + (", through the safety filter)" if filtered
                                                 else ")")
        episodes_drawn = []
        for k in range(3):
            traj, state = rollout_episode(flown, fn, jax.random.key(seed + k), params,
                                          init_carry=carry)
            episodes_drawn.append((traj, state, f"{label}, episode {k}"))
        registry.load_member(spec.viewer)(episodes_drawn, flown, params, out, label)
    return report


SIMS = ("point-mass", "crazyflow")


def _with_carry(planned) -> tuple:
    """A planner's (policy_fn, initial carry); a stateless planner gives the function alone."""
    return planned if isinstance(planned, tuple) else (planned, None)


def eval_dir(run_dir: Path, seed_index: int) -> Path:
    """Where evaluate writes by default: beside the run's checkpoints, or the policy file."""
    base = run_dir.parent if run_dir.is_file() else run_dir
    return base / ("eval" if seed_index == 0 else f"eval_seed{seed_index}")


def format_table(report: EvaluationReport) -> str:
    """The report as a text table. "crashed": UAVs crashed of the flights flown, as a rate and
    a count; "p": the exact paired test of those crashes against the baseline's (two-sided);
    returns with their 95% half-widths (the difference to the baseline paired by scenario)."""
    first = next(iter(report.results.values()))
    extra = [k for k in ("coverage",) if k in first]  # the env's headline metric, if it has one
    vs = f"vs {report.baseline}"
    rows = [f"{'policy':<31} {'at goal':>8} {'team':>6} {'crashed':>13} {'p':>6} "
            + "".join(f"{k:>9} " for k in extra)
            + f"{'return':>16} {vs:>16} {'length':>7} {'filtered':>8}"
            + (f" {'track m':>8}" if report.sim == "crazyflow" else "")]
    for name, r in report.results.items():
        ret = r["return"]
        half = (ret["ci95"][1] - ret["ci95"][0]) / 2
        diff = r[f"return_minus_{report.baseline}"]
        diff_half = (diff["ci95"][1] - diff["ci95"][0]) / 2
        crash = r["crash_rate"]
        crashed = f"{crash['mean']:.2%} {crash['events']:>5}"
        filtered = f"{r['shield']['intervention_rate']:>8.1%}" if "shield" in r else ""
        rows.append(f"{name:<31} {r['success_rate']['mean']:>8.1%} "
                    f"{r['team_success_rate']['mean']:>6.1%} {crashed:>13} "
                    f"{r[f'crashes_vs_{report.baseline}']['p']:>6.3f} "
                    + "".join(f"{r[k]['mean']:>9.1%} " for k in extra)
                    + f"{ret['mean']:>+9.3f} ± {half:.3f} "
                    f"{diff['mean']:>+9.3f} ± {diff_half:.3f} "
                    f"{r['episode_length']['mean']:>7.1f} {filtered:>8}"
                    + (f" {r['tracking_error_m']['mean']:>8.2f}" if "tracking_error_m" in r
                       else ""))
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m jaxuav.evaluate", description=__doc__.split(
        "\n")[0])
    ap.add_argument("run_dir", help="a run directory, or a saved policy file (policy.msgpack, "
                                    "or a folder holding one, e.g. an experiment's cell)")
    ap.add_argument("--checkpoint", type=non_negative_int,
                    help="checkpoint step (default: latest)")
    ap.add_argument("--episodes", type=positive_int, default=1000)
    ap.add_argument("--num-uavs", "--num-agents", dest="num_uavs", type=positive_int,
                    help="evaluate with another number of agents (UAVs)")
    ap.add_argument("--seed", type=non_negative_int, default=1000,
                    help="seed of the evaluation scenarios")
    ap.add_argument("--seed-index", type=non_negative_int, default=0,
                    help="which trained seed of a num_seeds > 1 run (0 .. num_seeds - 1)")
    ap.add_argument("--out", help="output directory (default: RUN_DIR/eval, or "
                                   "RUN_DIR/eval_seed<I> for --seed-index I)")
    ap.add_argument("--no-pictures", action="store_true")
    ap.add_argument("--weights", help="reward weights alpha,beta,gamma to fly a "
                                      "weights=conditioned policy for, e.g. 0.2,0.3,0.5")
    ap.add_argument("--weights-grid", metavar="K|LIST",
                    help="Pareto front of a conditioned policy: K points per simplex edge "
                         "(e.g. 5), or weight vectors 'a,b,c;d,e,f'; writes OUT/pareto/")
    ap.add_argument("--compare", nargs="+", default=[], metavar="RUN_DIR",
                    help="with --weights-grid: fixed-weight runs to put on the same front")
    ap.add_argument("--sim", default="point-mass", choices=SIMS,
                    help="crazyflow: also fly the policy and planners on crazyflow's quadrotor "
                         "models (UAV worlds; extra jaxuav[crazyflow])")
    ap.add_argument("--vehicle", default="x500", help="with --sim crazyflow: "
                    f"{', '.join(crazyflow.VEHICLES)}")
    ap.add_argument("--dynamics", default="so_rpy", help="with --sim crazyflow: crazyflow's "
                    "dynamics model of the vehicle (x500: "
                    f"{', '.join(crazyflow.DYNAMICS['x500'])})")
    ap.add_argument("overrides", nargs="*", help="env.key=value changes, recorded in metrics")
    args = ap.parse_intermixed_args(argv)
    try:
        if args.weights_grid is not None:
            return _front(args)
        report = evaluate(args.run_dir, args.episodes, args.checkpoint, args.num_uavs,
                           args.overrides, args.seed, not args.no_pictures, args.seed_index,
                           args.out, args.weights, args.sim, args.vehicle, args.dynamics)
    except (PolicyLoadError, ConfigError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"{report.episodes} episodes of {report.env}, {report.num_uavs} agents (trained with "
          f"{report.trained_num_uavs}), checkpoint {report.checkpoint}, trained seed "
          f"{report.trained_seed}, reward weights {report.weights} ({report.trained_weights} "
          f"weights in training)")
    print(format_table(report))
    print(f"wrote {report.out}")
    return 0


def _front(args) -> int:
    if args.overrides or args.num_uavs or args.weights:
        raise ValueError("--weights-grid: evaluates the run as trained; leave out --weights, "
                         "--num-uavs and env overrides")
    out = Path(args.out) if args.out else eval_dir(Path(args.run_dir), args.seed_index)
    front = evaluate_front(args.run_dir, args.weights_grid, args.episodes,
                           args.seed, args.compare, out / "pareto", args.checkpoint,
                           args.seed_index, pictures=not args.no_pictures)
    print(format_front(front))
    print(f"wrote {out / 'pareto'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
