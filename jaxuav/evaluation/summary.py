"""Per-episode statistics of `rollout_stats` on a `UAVEnv` as means with 95% CIs."""

from __future__ import annotations

import numpy as np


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
