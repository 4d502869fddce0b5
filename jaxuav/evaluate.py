"""Evaluate a trained run: `python -m jaxuav.evaluate RUN_DIR`.

Reloads the run's own config and checkpoint (never the current defaults), rolls out N episodes
with the policy's mean action and with sampled actions, and the same scenarios (same keys)
with the reference controller and a random policy, then writes RUN_DIR/eval/metrics.json, a
picture of a few episodes, an animation of the first (episode_0.gif), an interactive 3D replay
of them (replay.html, self-contained), and waypoint CSVs, and prints a summary table.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
from pathlib import Path

import jax
import numpy as np

from jaxuav import rundir
from jaxuav.baselines import random_policy, reference_policy
from jaxuav.config import NUM_REWARD_COMPONENTS, ConfigError, override
from jaxuav.env.conditioning import check_weights
from jaxuav.evaluation import rollout_episode, rollout_stats
from jaxuav.evaluation.summary import mean_ci, summarise
from jaxuav.policy import Policy, PolicyLoadError
from jaxuav.registry import make_env
from jaxuav.safety import shield_rates

SHAPE_KEYS = ("fc_size", "rnn_size", "rnn", "cell", "critic", "activation",
              "env.num_neighbours", "env.num_obstacles_observed", "env.patch_half",
              "env.num_rays")


@dataclasses.dataclass
class EvaluationReport:
    """What `evaluate` measured; `to_dict()` is RUN_DIR/eval/metrics.json.

    results: {policy name: {metric: {"mean", "ci95": [lo, hi]} or a number}} for policy_mean,
    policy_mean_shielded (through the safety filter), policy_stochastic, reference,
    reference_shielded and random, all flown on the same scenarios; shielded rows also hold
    "shield": the filter's intervention rate, mean action change and causes.
    """

    run_dir: str
    checkpoint: int
    episodes: int
    seed: int  # of the evaluation scenarios
    seed_index: int
    trained_seed: int
    out: str
    num_uavs: int
    trained_num_uavs: int
    overrides: list
    results: dict
    weights: list  # the reward weights (alpha, beta, gamma) every policy's return is weighted by
    trained_weights: str  # "fixed" or "conditioned"
    shield: str  # the run's shield setting ("off", "eval", "train")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def evaluate(run_dir: str | Path, episodes: int = 1000, step: int | None = None,
             num_uavs: int | None = None, overrides: list[str] = (), seed: int = 1000,
             pictures: bool = True, seed_index: int = 0, out: str | Path | None = None,
             weights=None) -> EvaluationReport:
    """Evaluate trained seed `seed_index` of the run and write `out`, by default RUN_DIR/eval/
    (for index 0) or RUN_DIR/eval_seed<index>/.

    weights: the ω (alpha, beta, gamma) to fly a weight-conditioned policy for (text
    "0.2,0.3,0.5" or a sequence; scaled to sum to 1 with a notice); every policy's return is
    weighted by it. A fixed-weight policy refuses any ω but its own."""
    run_dir = Path(run_dir)
    if weights is not None:  # a malformed ω is refused before anything is loaded
        check_weights(weights, NUM_REWARD_COMPONENTS)
    policy = Policy.load(run_dir, seed_index, step)
    config = policy.config
    omega = policy.weights(weights)
    changed = list(overrides) + ([f"env.num_uavs={num_uavs}"] if num_uavs else [])
    refused = [o.split("=")[0] for o in changed if o.split("=")[0] in SHAPE_KEYS]
    if refused:
        raise ConfigError([f"{k}: the checkpoint's networks depend on it, so evaluation cannot "
                           f"change it (train a new run instead)" for k in refused])
    if changed:
        config = override(config, changed)
    env = make_env(config)
    params = policy.env_params_for(config.env_params(), omega)
    n = config.env.num_uavs
    hidden = policy.init_hidden(n)
    key = jax.random.key(seed)
    shielded = policy.shielded_env(env)
    policies = {  # name: (policy_fn, initial carry, env it flies in)
        "policy_mean": (policy.rollout_fn(True, omega), hidden, env),
        "policy_mean_shielded": (policy.rollout_fn(True, omega), hidden, shielded),
        "policy_stochastic": (policy.rollout_fn(False, omega), hidden, env),
        "reference": (reference_policy(env, params), None, env),
        "reference_shielded": (reference_policy(env, params), None, shielded),
        "random": (random_policy(env.action_size), None, env),
    }
    results, returns = {}, {}
    for name, (fn, carry, flown) in policies.items():
        stats = rollout_stats(flown, fn, key, episodes, params, init_carry=carry)
        results[name] = summarise(stats, n, float(params.dt))
        if flown is shielded:
            results[name]["shield"] = shield_rates(stats)
        returns[name] = np.asarray(stats["return"])
    # Every policy flew the same scenarios (same key), so the return difference to the
    # reference controller can be compared episode by episode: a much tighter interval than
    # comparing the two means' own intervals.
    for name in results:
        results[name]["return_minus_reference"] = mean_ci(returns[name] - returns["reference"])
    out = Path(out) if out is not None else eval_dir(run_dir, seed_index)
    out.mkdir(parents=True, exist_ok=True)
    report = EvaluationReport(
        run_dir=str(run_dir), checkpoint=policy.step, episodes=episodes, seed=seed,
        seed_index=seed_index, trained_seed=config.seed + seed_index, out=str(out),
        num_uavs=n, trained_num_uavs=policy.config.env.num_uavs, overrides=changed,
        results=results, weights=np.asarray(params.reward_weights).tolist(),
        trained_weights=config.weights, shield=config.shield)
    rundir.write_json(out / "metrics.json", report.to_dict())
    if pictures:  # the policy as it is meant to fly: through the filter unless shield=off
        name = "policy_mean" if config.shield == "off" else "policy_mean_shielded"
        fn, carry, flown = policies[name]
        _pictures(flown, params, (fn, carry), out, seed,
                  "learned policy (mean action" + (")" if config.shield == "off"
                                                   else ", through the safety filter)"))
    return report


def eval_dir(run_dir: Path, seed_index: int) -> Path:
    return run_dir / ("eval" if seed_index == 0 else f"eval_seed{seed_index}")


def _pictures(env, params, policy, out: Path, seed: int, label: str, count: int = 3) -> None:
    """trajectories*.png, episode_0.gif, waypoints/episode_*.csv and replay.html (all
    `count` episodes in one interactive 3D page)."""
    from jaxuav.plotting import animate_episode, plot_episode
    from jaxuav.replay import write_replay_html

    fn, carry = policy
    (out / "waypoints").mkdir(exist_ok=True)
    episodes = []
    for k in range(count):
        traj, state = rollout_episode(env, fn, jax.random.key(seed + k), params,
                                      init_carry=carry)
        arrived, crashed = int(np.sum(state.arrived)), int(np.sum(state.crashed))
        title = (f"{label}, episode {k}: {arrived}/{env.num_uavs} arrived, "
                 f"{crashed} crashed, coverage {float(np.mean(state.covered)):.0%}")
        name = "trajectories.png" if k == 0 else f"trajectories_{k}.png"
        plot_episode(traj, state, params, out / name, title=title)
        write_waypoints(traj, params, out / "waypoints" / f"episode_{k}.csv")
        if k == 0:
            animate_episode(traj, state, params, out / "episode_0.gif")
        episodes.append((traj, state, f"episode {k}"))
    write_replay_html(episodes, params, out / "replay.html",
                      title=label)


def write_waypoints(traj: dict, params, path: Path) -> None:
    """One row per UAV and time step: t (s), uav, x, y, z (m), vx, vy, vz (m/s), status."""
    pos = np.asarray(traj["pos"])
    dt = float(params.dt)
    vel = np.concatenate([np.diff(pos, axis=0) / dt, np.zeros((1,) + pos.shape[1:])], 0)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "uav", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "status"])
        for t in range(pos.shape[0]):
            for i in range(pos.shape[1]):
                status = ("crashed" if traj["crashed"][t, i] else
                          "arrived" if traj["arrived"][t, i] else "flying")
                w.writerow([f"{t * dt:.2f}", i, *(f"{v:.3f}" for v in pos[t, i]),
                            *(f"{v:.3f}" for v in vel[t, i]), status])


def format_table(report: EvaluationReport) -> str:
    rows = [f"{'policy':<21} {'at target':>10} {'team':>6} {'crashed':>8} {'coverage':>9} "
            f"{'return':>16} {'vs reference':>16} {'length':>7} {'filtered':>8}"]
    for name, r in report.results.items():
        ret = r["return"]
        half = (ret["ci95"][1] - ret["ci95"][0]) / 2
        diff = r["return_minus_reference"]
        diff_half = (diff["ci95"][1] - diff["ci95"][0]) / 2
        filtered = f"{r['shield']['intervention_rate']:>8.1%}" if "shield" in r else ""
        rows.append(f"{name:<21} {r['success_rate']['mean']:>10.1%} "
                    f"{r['team_success_rate']['mean']:>6.1%} {r['crash_rate']['mean']:>8.1%} "
                    f"{r['coverage']['mean']:>9.1%} {ret['mean']:>+9.3f} ± {half:.3f} "
                    f"{diff['mean']:>+9.3f} ± {diff_half:.3f} "
                    f"{r['episode_length']['mean']:>7.1f} {filtered}")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m jaxuav.evaluate", description=__doc__.split(
        "\n")[0])
    ap.add_argument("run_dir")
    ap.add_argument("--checkpoint", type=int, help="checkpoint step (default: latest)")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--num-uavs", type=int, help="evaluate with another number of UAVs")
    ap.add_argument("--seed", type=int, default=1000, help="seed of the evaluation scenarios")
    ap.add_argument("--seed-index", type=int, default=0,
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
    ap.add_argument("overrides", nargs="*", help="env.key=value changes, recorded in metrics")
    args = ap.parse_intermixed_args(argv)
    try:
        if args.weights_grid is not None:
            return _front(args)
        report = evaluate(args.run_dir, args.episodes, args.checkpoint, args.num_uavs,
                           args.overrides, args.seed, not args.no_pictures, args.seed_index,
                           args.out, args.weights)
    except (PolicyLoadError, ConfigError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"{report.episodes} episodes, {report.num_uavs} UAVs (trained with "
          f"{report.trained_num_uavs}), checkpoint {report.checkpoint}, trained seed "
          f"{report.trained_seed}, reward weights {report.weights} ({report.trained_weights} "
          f"weights in training)")
    print(format_table(report))
    print(f"wrote {report.out}")
    return 0


def _front(args) -> int:
    from jaxuav.evaluation.front import evaluate_front, format_front, parse_grid

    if args.overrides or args.num_uavs or args.weights:
        raise ValueError("--weights-grid: evaluates the run as trained; leave out --weights, "
                         "--num-uavs and env overrides")
    out = Path(args.out) if args.out else eval_dir(Path(args.run_dir), args.seed_index)
    front = evaluate_front(args.run_dir, parse_grid(args.weights_grid), args.episodes,
                           args.seed, args.compare, out / "pareto", args.checkpoint,
                           args.seed_index)
    print(format_front(front))
    print(f"wrote {out / 'pareto'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
