"""What an episode report says about the UAV world beyond the generic entries
(`jaxuav.evaluation.summary`): crash rates by cause, UAVs still flying at the end, path
lengths, times to target, geofence contacts and the closest approach between UAVs."""

from __future__ import annotations

import numpy as np

from jaxuav.stats import Counts, counts_of


def report(stats: dict, env, params) -> dict:
    """Entries of `summarise` for per-episode statistics of a UAV env (or a wrapper of one):
    per-episode arrays (the summary gives their mean and CI), `Counts` of UAVs (rates with
    exact intervals: crashes by cause, still flying), or single numbers, or None where there
    is nothing to measure."""
    num_uavs, dt = env.num_agents, float(params.dt)
    arrival = np.where(stats["arrival_step"] >= 0, stats["arrival_step"] * dt, np.nan)
    arrived_any = np.isfinite(arrival).any(-1)
    finite_sep = np.where(np.isfinite(stats["min_separation"]), stats["min_separation"], np.nan)
    # ground, obstacle, uav; a vehicle model adds its own (jaxuav.envs.crazyflow: flip, ...)
    causes = {k[len("crash_"):]: Counts(np.asarray(v, np.int64), num_uavs)
              for k, v in stats.items() if k.startswith("crash_")}
    still = counts_of(1.0 - stats["arrivals"] - stats["crashes"], num_uavs)
    vehicle = {f"{k}_m" if k == "tracking_error" else k: stats[k]
               for k in ("tracking_error", "saturated_steps") if k in stats}
    return {
        **vehicle,
        **{f"crash_rate_{c}": rate for c, rate in causes.items()},
        "still_flying_rate": still,
        "path_length_m": stats["path_length"].mean(-1),
        "time_to_target_s": np.nanmean(arrival[arrived_any], -1) if arrived_any.any() else None,
        "geofence_contacts": stats["fence_contacts"],
        "min_separation_m": float(np.nanmin(finite_sep)) if np.isfinite(finite_sep).any()
        else None,
    }
