"""The learning-curve figure of a run (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

TITLES = {"return": "team return per episode", "success_rate": "agents at their goal",
          "crash_rate": "agents crashed", "entropy": "policy entropy"}


def panels(env) -> list[str]:
    """The metrics a run's learning curve shows, from what its env logs: return, success and
    crashes, the env's logged scalar episode metrics, each reward component, the entropy."""
    logged = [k for k, m in env.episode_metrics.items() if m.logged and m.shape == ()
              and not k.startswith("crash_") and not k.startswith("shield_")
              and k != "flying_steps"]
    return ["return", "success_rate", "crash_rate", *logged,
            *(f"r_{name}" for name in env.reward_components), "entropy"]


def plot_learning_curve(rows: list[dict], path: str | Path, keys: list[str]) -> None:
    """rows: metrics.jsonl rows (one per update and seed), keys: the metrics to draw, one
    panel each. Mean over seeds, with min-max band."""
    # Imported here, not with the module: every training process imports this one, and only
    # one that finishes draws (matplotlib's import is a third of a second).
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seeds = sorted({r["seed"] for r in rows})
    keys = [k for k in keys if k in rows[0]]
    cols = min(4, len(keys))
    rows_of_panels = -(-len(keys) // cols)
    width, height = 4 * cols, 3.5 * rows_of_panels  # inches
    fig, axes = plt.subplots(rows_of_panels, cols, figsize=(width, height), squeeze=False)
    # Fixed margins in inches (room for the tick labels, each panel's title and x label, and
    # the figure's title): a layout engine measured every text at each save, 0.4 s a run.
    fig.subplots_adjust(left=0.55 / width, right=1 - 0.15 / width, bottom=0.5 / height,
                        top=1 - 0.7 / height, wspace=0.6 / (4 - 0.7), hspace=0.95 / (3.5 - 1.2))
    for ax in axes.flat[len(keys):]:
        ax.set_visible(False)
    for ax, key in zip(axes.flat, keys):
        title = TITLES.get(key, key.replace("_", " ") + " per episode")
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
    fig.suptitle(f"learning curves ({len(seeds)} seed{'s' if len(seeds) > 1 else ''})")
    fig.savefig(path, dpi=90)
    plt.close(fig)
