"""Statistics over seeds, Markdown tables and figures shared by the experiments.

Each training seed is one independent sample: a cell's score is its mean over the evaluation
episodes, and a group's interval is the Student-t 95% interval over its seeds (so it holds the
seed-to-seed spread, not only the episode noise). Differences between two groups use Welch's
interval (unequal variances). The statistics themselves are `jaxuav.stats`'.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

from jaxuav.stats import mean_ci, rate  # noqa: E402

# (summary key, column title, format): the final metrics every table reports.
METRICS = (("return", "return", "+.3f"), ("success_rate", "at target", ".1%"),
           ("crash_rate", "crashed", ".2%"), ("crash_rate_ground", "ground", ".2%"),
           ("crash_rate_obstacle", "obstacle", ".2%"), ("crash_rate_uav", "UAV-UAV", ".2%"),
           ("coverage", "coverage", ".1%"), ("time_to_target_s", "time to target s", ".1f"))


def score(summary: dict, key: str) -> float:
    """A cell's mean of one metric (NaN where it does not exist, e.g. no UAV arrived)."""
    v = summary.get(key)
    return float("nan") if v is None else float(v["mean"] if isinstance(v, dict) else v)


def over_seeds(values) -> dict | None:
    """mean_ci over the finite values (None if there are none)."""
    v = np.asarray([x for x in values if np.isfinite(x)], np.float64)
    return mean_ci(v) if v.size else None


def with_counts(summary: dict, num_agents: int) -> dict:
    """An evaluation summary whose rates are counts with exact intervals. A record written
    before rates were counts holds per-episode means; each episode's fraction was a count of
    num_agents (teams: of 1), so the counts are mean x trials, rounded."""
    out = dict(summary)
    episodes = int(summary.get("episodes", 0))
    for key, value in summary.items():
        is_rate = key in ("success_rate", "crash_rate", "still_flying_rate") or \
            key.startswith("crash_rate_")
        if (is_rate or key == "team_success_rate") and isinstance(value, dict) \
                and "events" not in value and episodes:
            trials = episodes * (1 if key == "team_success_rate" else num_agents)
            out[key] = rate(round(value["mean"] * trials), trials)
    return out


def pair(summary: dict | None) -> str:
    """"return, at target" of one evaluation summary ("-" if missing)."""
    if summary is None:
        return "-"
    return f"{score(summary, 'return'):+.3f}, {score(summary, 'success_rate'):.1%}"


def fmt(ci: dict | None, spec: str) -> str:
    """A mean or rate with its interval; a rate (with "events") also its count of trials."""
    if ci is None:
        return "-"
    lo, hi = ci["ci95"]
    count = f" ({ci['events']}/{ci['trials']})" if "events" in ci else ""
    if ci.get("n", 2) == 1 or lo == hi:
        return f"{ci['mean']:{spec}}{count}"
    return f"{ci['mean']:{spec}} [{lo:{spec}}, {hi:{spec}}]{count}"


def group_metrics(summaries: list[dict]) -> dict:
    """{metric: interval} of the evaluation summaries of a group's seeds: a rate that every
    summary counts (events of trials) is pooled over the seeds' flights with its exact
    interval; any other metric is the Student-t interval over the seeds' means."""
    out = {}
    for key, _, _ in METRICS:
        entries = [s.get(key) for s in summaries]
        if entries and all(isinstance(e, dict) and "events" in e for e in entries):
            out[key] = rate(sum(e["events"] for e in entries), sum(e["trials"] for e in entries))
        else:
            out[key] = over_seeds([score(s, key) for s in summaries])
    return out


def episode_metrics(summary: dict) -> dict:
    """The metrics of one evaluation (one planner, no seeds), with their intervals over
    episodes (rates: over its UAV flights)."""
    return {k: summary.get(k) for k, _, _ in METRICS}


def metrics_table(rows: dict[str, dict], seeds: dict[str, int], first: str = "") -> str:
    """Markdown table: one row per group (label -> group_metrics), a seeds column."""
    head = f"| {first or 'policy'} | seeds | " + " | ".join(t for _, t, _ in METRICS) + " |"
    lines = [head, "|" + "---|" * (len(METRICS) + 2)]
    for label, m in rows.items():
        lines.append(f"| {label} | {seeds[label]} | " +
                     " | ".join(fmt(m[k], f) for k, _, f in METRICS) + " |")
    return "\n".join(lines)


def curve_band(curves: list[dict], key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(env steps, mean, half-width of the 95% t-interval) over seeds' learning curves."""
    length = min(len(c["env_steps"]) for c in curves)
    x = np.asarray(curves[0]["env_steps"][:length], np.float64)
    y = np.stack([np.asarray(c[key][:length], np.float64) for c in curves])
    n = len(curves)
    half = stats.t.ppf(0.975, n - 1) * y.std(0, ddof=1) / np.sqrt(n) if n > 1 else 0 * x
    return x, y.mean(0), half


def plot_curves(panels: dict[str, dict[str, list[dict]]], keys: list[tuple[str, str]],
                path: Path, title: str, smooth: int = 5) -> None:
    """Learning curves: one column per panel ({panel: {line label: [curve per seed]}}), one
    row per (metric key, axis title); each line the mean over seeds with its 95% band, a
    running mean over `smooth` updates."""
    fig, axes = plt.subplots(len(keys), len(panels), squeeze=False, sharex="col",
                             figsize=(4.2 * len(panels), 3.1 * len(keys)),
                             constrained_layout=True)
    for j, (panel, lines) in enumerate(panels.items()):
        for i, (key, ylabel) in enumerate(keys):
            ax = axes[i, j]
            for label, curves in lines.items():
                if not curves:
                    continue
                x, m, h = curve_band(curves, key)
                k = max(1, min(smooth, len(m)))
                kernel = np.ones(k) / k
                m, h = (np.convolve(v, kernel, "valid") for v in (m, h))
                x = x[k - 1:]
                ax.plot(x, m, lw=1.4, label=f"{label} ({len(curves)})")
                ax.fill_between(x, m - h, m + h, alpha=0.2)
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(panel)
            if j == 0:
                ax.set_ylabel(ylabel)
            if i == len(keys) - 1:
                ax.set_xlabel("env steps")
        axes[0, j].legend(fontsize=7)
    fig.suptitle(title + " (mean and 95% band over seeds; seeds in brackets)")
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_bars(groups: dict[str, dict[str, dict | None]], keys: list[tuple[str, str]],
              path: Path, title: str) -> None:
    """Bar chart with 95% error bars: one panel per (metric key, title), one cluster per
    group ({cluster: {bar label: {metric: mean_ci}}})."""
    fig, axes = plt.subplots(1, len(keys), figsize=(4.6 * len(keys), 3.8), squeeze=False,
                             constrained_layout=True)
    clusters = list(groups)
    bars = list(dict.fromkeys(b for g in groups.values() for b in g))
    width = 0.8 / max(len(bars), 1)
    for ax, (key, ylabel) in zip(axes[0], keys):
        for b, bar in enumerate(bars):
            xs, ms, errs = [], [], []
            for c, cluster in enumerate(clusters):
                ci = (groups[cluster].get(bar) or {}).get(key)
                if ci is None:
                    continue
                xs.append(c + (b - (len(bars) - 1) / 2) * width)
                ms.append(ci["mean"])
                errs.append([[ci["mean"] - ci["ci95"][0]], [ci["ci95"][1] - ci["mean"]]])
            if xs:
                err = np.concatenate(errs, axis=1)
                ax.bar(xs, ms, width, yerr=err, capsize=2, label=bar)
        ax.set_xticks(range(len(clusters)), clusters, fontsize=8)
        ax.set_title(ylabel)
        ax.grid(alpha=0.3, axis="y")
    axes[0, -1].legend(fontsize=7, loc="best")
    fig.suptitle(title)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_points(series: dict[str, tuple[list, list, str]], path: Path, xlabel: str,
                ylabel: str, title: str) -> None:
    """Scatter plot: {label: (xs, ys, marker)}, one colour per series (empty ones left out)."""
    fig, ax = plt.subplots(figsize=(7.5, 5.2), constrained_layout=True)
    for name, (xs, ys, marker) in series.items():
        if xs:
            ax.scatter(xs, ys, marker=marker, s=40 if marker == "." else 22, alpha=0.7,
                       label=f"{name} ({len(xs)})")
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    ax.grid(alpha=0.3)
    if any(xs for xs, _, _ in series.values()):
        ax.legend(fontsize=8)
    fig.savefig(path, dpi=90)
    plt.close(fig)
