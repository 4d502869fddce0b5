"""The learning-curve figure of a run (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

PANELS = [("return", "team return per episode"), ("success_rate", "UAVs at target"),
          ("crash_rate", "UAVs crashed"), ("coverage", "ground covered"),
          ("r_time", "r_time per episode"), ("r_safety", "r_safety per episode"),
          ("r_coverage", "r_coverage per episode"), ("entropy", "policy entropy")]


def plot_learning_curve(rows: list[dict], path: str | Path) -> None:
    """rows: metrics.jsonl rows (one per update and seed). Mean over seeds, with min-max band."""
    seeds = sorted({r["seed"] for r in rows})
    fig, axes = plt.subplots(2, 4, figsize=(16, 7), constrained_layout=True)
    for ax, (key, title) in zip(axes.flat, PANELS):
        curves = []
        for s in seeds:
            pts = sorted((r["env_steps"], r[key]) for r in rows if r["seed"] == s)
            curves.append(np.array(pts))
        length = min(len(c) for c in curves)
        x = curves[0][:length, 0]
        y = np.stack([c[:length, 1] for c in curves])
        ax.plot(x, y.mean(0), lw=1.5)
        if len(seeds) > 1:
            ax.fill_between(x, y.min(0), y.max(0), alpha=0.25)
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    fig.suptitle(f"MAPPO learning curves ({len(seeds)} seed{'s' if len(seeds) > 1 else ''})")
    fig.savefig(path, dpi=90)
    plt.close(fig)
