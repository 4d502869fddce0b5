"""Per-episode statistics of `rollout_stats` as means and rates with 95% intervals, for any env
of the contract (the statistics are `jaxuav.stats`').

Every name comes from the env: `r_<name>` for each of its reward components, and each of its
scalar episode metrics reduced by sum or last. An env's registry entry may add entries of its
own (`EnvSpec.report`), e.g. the UAV world's crash causes and times to target.

Rates of agents (at target, crashed) and of teams (every agent at target) are counts over
agent flights or episodes with exact intervals: {"mean", "ci95", "events", "trials"}; every
other entry is a mean over episodes with its Student-t interval: {"mean", "ci95", "n"}.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from jaxuav.stats import Counts, counts_of, mean_ci


def summarise(stats: dict, env, params, report: Callable[..., dict] | None = None) -> dict:
    """Means, rates and intervals over the episodes of `rollout_stats(env, ...)`.
    report(stats, env, params) gives env-specific entries: per-episode arrays (summarised as
    mean and interval here), `Counts` (summarised as a rate), or single numbers and None (kept
    as they are)."""
    components = np.asarray(stats["components"])
    n = env.num_agents
    out = {
        "return": mean_ci(stats["return"]),
        **{f"r_{name}": mean_ci(components[:, i])
           for i, name in enumerate(env.reward_components)},
        "success_rate": counts_of(stats["arrivals"], n).rate(),
        "team_success_rate": Counts(np.asarray(stats["success"], np.int64), 1).rate(),
        "crash_rate": counts_of(stats["crashes"], n).rate(),
        "episode_length": mean_ci(stats["length"]),
        **{name: mean_ci(stats[name]) for name, m in env.episode_metrics.items()
           if m.shape == () and m.reduce in ("sum", "last")},
        "episodes": int(len(stats["return"])),
        "agent_flights": int(len(stats["return"])) * n,
    }
    if report is not None:
        out.update({k: _entry(v) for k, v in report(stats, env, params).items()})
    return out


def _entry(value):
    if value is None:
        return None
    if isinstance(value, Counts):
        return value.rate()
    return mean_ci(value) if np.ndim(value) else float(value)
