"""What a run tells its user: metrics rows, the progress line, non-finite checks, and the
final summary.json and learning curve. Every metric name comes from the algorithm and the env
(`learning_curve.panels`), none is hard-coded here."""

from __future__ import annotations

import math
from pathlib import Path

import jax
import numpy as np

from jaxuav import rundir
from jaxuav.config import Config
from jaxuav.host.learning_curve import panels, plot_learning_curve


def nonfinite(metrics: dict, params, loss_keys, first_update: int) -> str | None:
    """The first loss or parameter that became NaN or inf, or None."""
    for k in loss_keys:
        v = np.asarray(metrics[k])
        if not np.all(np.isfinite(v)):
            update = first_update + int(np.argmax(~np.isfinite(v).all(axis=0))) + 1
            return f"{k} became non-finite at update {update}"
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        if not np.all(np.isfinite(np.asarray(leaf))):
            return f"parameter {jax.tree_util.keystr(path)} became non-finite"
    return None


def rows(metrics: dict, first_update: int, config: Config, steps_per_s: float,
         elapsed: float) -> list[dict]:
    """metrics.jsonl rows of one chunk: one per update and seed."""
    host = {k: np.asarray(v) for k, v in metrics.items()}  # (seeds, updates)
    seeds, updates = next(iter(host.values())).shape[:2]
    out = []
    for u in range(updates):
        for s in range(seeds):
            update = first_update + u + 1
            row = {"update": update, "seed": config.seed + s,
                   "env_steps": update * config.env_steps_per_update}
            row.update({k: float(v[s, u]) for k, v in host.items()})
            row.update(steps_per_s=steps_per_s, time_s=elapsed)
            out.append(row)
    return out


def progress_bar(total: int, initial: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, initial=initial, unit="upd", dynamic_ncols=True)


def advance(bar, n: int, metrics: dict, keys: list[str], steps_per_s: float,
            env_steps: int) -> None:
    """Move the bar on by n updates; its text: the latest return, success and crash rates
    and the env's first logged metric (`keys`: the learning curve's panels)."""
    last = {k: float(np.mean(np.asarray(v)[:, -1])) for k, v in metrics.items()}
    shown = [f"{env_steps / 1e6:.2f}M steps", f"ret {last['return']:+.2f}",
             f"succ {last['success_rate']:.0%}", f"crash {last['crash_rate']:.0%}"]
    env_metric = next((k for k in keys if k not in ("return", "success_rate", "crash_rate")
                       and not k.startswith("r_") and k in last), None)
    shown += [f"{env_metric} {last[env_metric]:.3g}"] if env_metric else []
    text = " ".join(shown) + f" {steps_per_s:,.0f} steps/s"
    if bar is None:
        print(text, flush=True)
        return
    bar.set_postfix_str(text, refresh=False)
    bar.update(n)


def finish(run_dir: Path, config: Config, env, elapsed: float, compile_s: float,
           learning_curve: bool = True) -> None:
    """summary.json (the final window's means of the env's metrics) and learning_curve.png."""
    all_rows = rundir.read_metrics(run_dir / rundir.METRICS)
    last_updates = max(1, math.ceil(0.05 * config.num_updates))
    final = [r for r in all_rows if r["update"] > config.num_updates - last_updates]
    keys = [k for k in ["return", "success_rate", "team_success", "crash_rate",
                        "episode_length", *panels(env)] if k in all_rows[0]]
    keys = list(dict.fromkeys(k for k in keys if k != "entropy"))
    summary = {
        "updates": config.num_updates,
        "env_steps_per_seed": config.num_updates * config.env_steps_per_update,
        "num_seeds": config.num_seeds,
        "env": config.env.id,
        "algo": config.algo,
        "wall_time_s": elapsed,
        "compile_s": compile_s,
        "final": {k: float(np.mean([r[k] for r in final])) for k in keys},
        "final_window_updates": last_updates,
        "mean_steps_per_s": float(np.mean([r["steps_per_s"] for r in all_rows])),
        "jax": jax.__version__,  # results differ between releases by float rounding, or worse
    }
    rundir.write_json(run_dir / rundir.SUMMARY, summary)
    if learning_curve:
        plot_learning_curve(all_rows, run_dir / "learning_curve.png", panels(env))
    f = summary["final"]
    extra = "".join(f", {k} {f[k]:.3g}" for k in keys
                    if k not in ("return", "success_rate", "team_success", "crash_rate",
                                 "episode_length") and not k.startswith("r_"))
    print(f"done in {elapsed:.0f} s ({compile_s:.0f} s compiling). Final (last {last_updates} "
          f"updates): return {f['return']:+.3f}, agents at their goal {f['success_rate']:.1%}, "
          f"crashed {f['crash_rate']:.1%}{extra}. Run dir: {run_dir}")
