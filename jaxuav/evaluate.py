"""Evaluate a trained run: `python -m jaxuav.evaluate RUN_DIR`.

Reloads the run's own config and checkpoint (never the current defaults), rolls out N episodes
with the policy's mean action and with sampled actions, and the same scenarios (same keys)
with the reference controller and a random policy, then writes RUN_DIR/eval/metrics.json, a
picture of a few episodes, an animation of the first (episode_0.gif), and waypoint CSVs, and
prints a summary table.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import jax
import numpy as np
from jax.tree_util import Partial

from jaxuav.baselines import random_action, reference_policy, rollout_episode, rollout_stats
from jaxuav.config import ConfigError, from_dict, override
from jaxuav.policy import PolicyLoadError, initial_actor_hidden, load_policy, make_act
from jaxuav.train import make_env

SHAPE_KEYS = ("fc_size", "rnn_size", "rnn", "cell", "critic", "activation",
              "env.num_neighbours", "env.num_obstacles_observed", "env.patch_half",
              "env.num_rays")


def learned_policy(act, actor_params, deterministic: bool):
    """policy_fn(key, obs, carry, done) -> (action, carry) for rollout_stats."""
    def policy(params, key, obs, hidden, done):
        if deterministic:
            return act(params, obs, hidden, done)
        return act(params, obs, hidden, done, key)
    return Partial(policy, actor_params)


def mean_ci(x: np.ndarray) -> dict:
    """Mean and 95% normal-approximation confidence interval over episodes."""
    x = np.asarray(x, np.float64)
    half = 1.96 * x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else 0.0
    return {"mean": float(x.mean()), "ci95": [float(x.mean() - half), float(x.mean() + half)]}


def summarise(stats: dict, num_uavs: int, dt: float) -> dict:
    arrival = np.where(stats["arrival_step"] >= 0, stats["arrival_step"] * dt, np.nan)
    arrived_any = np.isfinite(arrival).any(-1)
    finite_sep = np.where(np.isfinite(stats["min_separation"]), stats["min_separation"], np.nan)
    causes = stats["crash_causes"] / num_uavs
    still = 1.0 - stats["arrivals"] - stats["crashes"]
    return {
        "return": mean_ci(stats["return"]),
        "r_time": mean_ci(stats["components"][:, 0]),
        "r_safety": mean_ci(stats["components"][:, 1]),
        "r_coverage": mean_ci(stats["components"][:, 2]),
        "success_rate": mean_ci(stats["arrivals"]),
        "team_success_rate": mean_ci(stats["success"]),
        "crash_rate": mean_ci(stats["crashes"]),
        "crash_rate_ground": mean_ci(causes[:, 0]),
        "crash_rate_obstacle": mean_ci(causes[:, 1]),
        "crash_rate_uav": mean_ci(causes[:, 2]),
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
             ) -> dict:
    """Evaluate trained seed `seed_index` of the run and write `out`, by default RUN_DIR/eval/
    (for index 0) or RUN_DIR/eval_seed<index>/; returns the metrics dict."""
    run_dir = Path(run_dir)
    config, actor_params, step = load_policy(run_dir, step, seed_index)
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
    act_mean, act_sample = make_act(config, True), make_act(config, False)
    hidden = initial_actor_hidden(config, n)
    key = jax.random.key(seed)
    policies = {
        "policy_mean": (learned_policy(act_mean, actor_params, True), hidden),
        "policy_stochastic": (learned_policy(act_sample, actor_params, False), hidden),
        "reference": (reference_policy(env, params), None),
        "random": (Partial(random_action), None),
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
    metrics = {"run_dir": str(run_dir), "checkpoint": step, "episodes": episodes, "seed": seed,
               "seed_index": seed_index, "trained_seed": config.seed + seed_index,
               "out": str(out),
               "num_uavs": n, "trained_num_uavs": from_dict(
                   json.loads((run_dir / "config.json").read_text())).env.num_uavs,
               "overrides": changed, "results": results}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    if pictures:
        _pictures(env, params, policies["policy_mean"], out, seed)
    return metrics


def eval_dir(run_dir: Path, seed_index: int) -> Path:
    return run_dir / ("eval" if seed_index == 0 else f"eval_seed{seed_index}")


def _pictures(env, params, policy, out: Path, seed: int, count: int = 3) -> None:
    from jaxuav.plotting import animate_episode, plot_episode

    fn, carry = policy
    (out / "waypoints").mkdir(exist_ok=True)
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


def format_table(metrics: dict) -> str:
    rows = [f"{'policy':<18} {'at target':>10} {'team':>6} {'crashed':>8} {'coverage':>9} "
            f"{'return':>16} {'vs reference':>16} {'length':>7}"]
    for name, r in metrics["results"].items():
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
        metrics = evaluate(args.run_dir, args.episodes, args.checkpoint, args.num_uavs,
                           args.overrides, args.seed, not args.no_pictures, args.seed_index,
                           args.out)
    except (PolicyLoadError, ConfigError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"{metrics['episodes']} episodes, {metrics['num_uavs']} UAVs (trained with "
          f"{metrics['trained_num_uavs']}), checkpoint {metrics['checkpoint']}, trained seed "
          f"{metrics['trained_seed']}")
    print(format_table(metrics))
    print(f"wrote {metrics['out']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
