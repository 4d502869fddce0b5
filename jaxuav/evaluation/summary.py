"""Per-episode statistics of `rollout_stats` as means with 95% CIs, for any env of the contract.

Every name comes from the env: `r_<name>` for each of its reward components, and each of its
scalar episode metrics reduced by sum or last. An env's registry entry may add entries of its
own (`EnvSpec.report`), e.g. the UAV world's crash causes and times to target.
"""

from __future__ import annotations

from typing import Callable

import numpy as np


def mean_ci(x: np.ndarray) -> dict:
    """Mean and 95% normal-approximation confidence interval over episodes."""
    x = np.asarray(x, np.float64)
    half = 1.96 * x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else 0.0
    return {"mean": float(x.mean()), "ci95": [float(x.mean() - half), float(x.mean() + half)]}


def summarise(stats: dict, env, params, report: Callable[..., dict] | None = None) -> dict:
    """Means and CIs over the episodes of `rollout_stats(env, ...)`. report(stats, env, params)
    gives env-specific entries: per-episode arrays (summarised as mean and CI here), or single
    numbers and None (kept as they are)."""
    components = np.asarray(stats["components"])
    out = {
        "return": mean_ci(stats["return"]),
        **{f"r_{name}": mean_ci(components[:, i])
           for i, name in enumerate(env.reward_components)},
        "success_rate": mean_ci(stats["arrivals"]),
        "team_success_rate": mean_ci(stats["success"]),
        "crash_rate": mean_ci(stats["crashes"]),
        "episode_length": mean_ci(stats["length"]),
        **{name: mean_ci(stats[name]) for name, m in env.episode_metrics.items()
           if m.shape == () and m.reduce in ("sum", "last")},
        "episodes": int(len(stats["return"])),
    }
    if report is not None:
        out.update({k: v if v is None else mean_ci(v) if np.ndim(v) else float(v)
                    for k, v in report(stats, env, params).items()})
    return out
