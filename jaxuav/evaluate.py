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
from jaxuav.config import ConfigError, override
from jaxuav.evaluation import rollout_episode, rollout_stats
from jaxuav.policy import Policy, PolicyLoadError
from jaxuav.registry import make_env

SHAPE_KEYS = ("fc_size", "rnn_size", "rnn", "cell", "critic", "activation",
              "env.num_neighbours", "env.num_obstacles_observed", "env.patch_half",
              "env.num_rays")


@dataclasses.dataclass
class EvaluationReport:
    """What `evaluate` measured; `to_dict()` is RUN_DIR/eval/metrics.json.

    results: {policy name: {metric: {"mean", "ci95": [lo, hi]} or a number}} for policy_mean,
    policy_stochastic, reference and random, all flown on the same scenarios.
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

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def mean_ci(x: np.ndarray) -> dict:
    """Mean and 95% normal-approximation confidence interval over episodes."""
    x = np.asarray(x, np.float64)
    half = 1.96 * x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else 0.0
    return {"mean": float(x.mean()), "ci95": [float(x.mean() - half), float(x.mean() + half)]}


def summarise(stats: dict, num_uavs: int, dt: float) -> dict:
    """Means and CIs over episodes of `rollout_stats` on a UAVEnv."""
    arrival = np.where(stats["arrival_step"] >= 0, stats["arrival_step"] * dt, np.nan)
    arrived_any = np.isfinite(arrival).any(-1)
    finite_sep = np.where(np.isfinite(stats["min_separation"]), stats["min_separation"], np.nan)
    causes = {c: stats[f"crash_{c}"] / num_uavs for c in ("ground", "obstacle", "uav")}
    still = 1.0 - stats["arrivals"] - stats["crashes"]
    return {
        "return": mean_ci(stats["return"]),
        "r_time": mean_ci(stats["components"][:, 0]),
        "r_safety": mean_ci(stats["components"][:, 1]),
        "r_coverage": mean_ci(stats["components"][:, 2]),
        "success_rate": mean_ci(stats["arrivals"]),
        "team_success_rate": mean_ci(stats["success"]),
        "crash_rate": mean_ci(stats["crashes"]),
        **{f"crash_rate_{c}": mean_ci(rate) for c, rate in causes.items()},
        "still_flying_rate": mean_ci(still),
        "coverage": mean_ci(stats["coverage"]),
        "episode_length": mean_ci(stats["length"]),
        "path_length_m": mean_ci(stats["path_length"].mean(-1)),
        "time_to_target_s": mean_ci(np.nanmean(arrival[arrived_any], -1))
        if arrived_any.any() else None,
        "geofence_contacts": mean_ci(stats["fence_contacts"]),
        "min_separation_m": float(np.nanmin(finite_sep)) if np.isfinite(finite_sep).any()
        else None,
        "episodes": int(len(stats["return"])),
    }


def evaluate(run_dir: str | Path, episodes: int = 1000, step: int | None = None,
             num_uavs: int | None = None, overrides: list[str] = (), seed: int = 1000,
             pictures: bool = True, seed_index: int = 0, out: str | Path | None = None
             ) -> EvaluationReport:
    """Evaluate trained seed `seed_index` of the run and write `out`, by default RUN_DIR/eval/
    (for index 0) or RUN_DIR/eval_seed<index>/."""
    run_dir = Path(run_dir)
    policy = Policy.load(run_dir, seed_index, step)
    config = policy.config
    changed = list(overrides) + ([f"env.num_uavs={num_uavs}"] if num_uavs else [])
    refused = [o.split("=")[0] for o in changed if o.split("=")[0] in SHAPE_KEYS]
    if refused:
        raise ConfigError([f"{k}: the checkpoint's networks depend on it, so evaluation cannot "
                           f"change it (train a new run instead)" for k in refused])
    if changed:
        config = override(config, changed)
    env = make_env(config)
    params = config.env_params()
    n = config.env.num_uavs
    hidden = policy.init_hidden(n)
    key = jax.random.key(seed)
    policies = {
        "policy_mean": (policy.rollout_fn(deterministic=True), hidden),
        "policy_stochastic": (policy.rollout_fn(deterministic=False), hidden),
        "reference": (reference_policy(env, params), None),
        "random": (random_policy(env.action_size), None),
    }
    results, returns = {}, {}
    for name, (fn, carry) in policies.items():
        stats = rollout_stats(env, fn, key, episodes, params, init_carry=carry)
        results[name] = summarise(stats, n, float(params.dt))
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
        results=results)
    rundir.write_json(out / "metrics.json", report.to_dict())
    if pictures:
        _pictures(env, params, policies["policy_mean"], out, seed)
    return report


def eval_dir(run_dir: Path, seed_index: int) -> Path:
    return run_dir / ("eval" if seed_index == 0 else f"eval_seed{seed_index}")


def _pictures(env, params, policy, out: Path, seed: int, count: int = 3) -> None:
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
        title = (f"learned policy (mean action), episode {k}: {arrived}/{env.num_uavs} arrived, "
                 f"{crashed} crashed, coverage {float(np.mean(state.covered)):.0%}")
        name = "trajectories.png" if k == 0 else f"trajectories_{k}.png"
        plot_episode(traj, state, params, out / name, title=title)
        write_waypoints(traj, params, out / "waypoints" / f"episode_{k}.csv")
        if k == 0:
            animate_episode(traj, state, params, out / "episode_0.gif")
        episodes.append((traj, state, f"episode {k}"))
    write_replay_html(episodes, params, out / "replay.html",
                      title="learned policy (mean action)")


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
    rows = [f"{'policy':<18} {'at target':>10} {'team':>6} {'crashed':>8} {'coverage':>9} "
            f"{'return':>16} {'vs reference':>16} {'length':>7}"]
    for name, r in report.results.items():
        ret = r["return"]
        half = (ret["ci95"][1] - ret["ci95"][0]) / 2
        diff = r["return_minus_reference"]
        diff_half = (diff["ci95"][1] - diff["ci95"][0]) / 2
        rows.append(f"{name:<18} {r['success_rate']['mean']:>10.1%} "
                    f"{r['team_success_rate']['mean']:>6.1%} {r['crash_rate']['mean']:>8.1%} "
                    f"{r['coverage']['mean']:>9.1%} {ret['mean']:>+9.3f} ± {half:.3f} "
                    f"{diff['mean']:>+9.3f} ± {diff_half:.3f} "
                    f"{r['episode_length']['mean']:>7.1f}")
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
    ap.add_argument("overrides", nargs="*", help="env.key=value changes, recorded in metrics")
    args = ap.parse_intermixed_args(argv)
    try:
        report = evaluate(args.run_dir, args.episodes, args.checkpoint, args.num_uavs,
                           args.overrides, args.seed, not args.no_pictures, args.seed_index,
                           args.out)
    except (PolicyLoadError, ConfigError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"{report.episodes} episodes, {report.num_uavs} UAVs (trained with "
          f"{report.trained_num_uavs}), checkpoint {report.checkpoint}, trained seed "
          f"{report.trained_seed}")
    print(format_table(report))
    print(f"wrote {report.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
