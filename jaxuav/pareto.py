"""Pareto-front measures for multi-objective policies (numpy, moocore, matplotlib).

A policy flown at a weight vector w (shape (R,), entries >= 0 summing to 1; R = 3 objectives:
time, safety, coverage) gives an objective vector J (R,): the mean over episodes of the
episode return of each *unweighted* reward component, higher is better. A set of policies (say
one fixed-weight policy per w, or one weight-conditioned policy flown at many w) gives a point
set (P, R), one row per policy/weight.

- `nondominated`: which points no other point of the set beats (maximisation).
- `Normalisation`: per-objective min-max scaling over the union of every set being compared,
  so sets are measured on the same scale; the hypervolume reference point lies `margin` of the
  range below the worst point seen, (-margin,) * R in normalised units.
- `hypervolume`: volume dominated by the normalised points above that reference point.
- `expected_utility`: mean over p of w_p . J_p (a conditioned policy, scored at its own weights).
- `set_expected_utility`: mean over w of max over s of w . J_s (best set member for each w).
"""

from __future__ import annotations

import dataclasses
import numbers
from pathlib import Path

import numpy as np

MOOCORE_HINT = "pip install moocore (a dependency of jaxuav: pip install -e .)"


def _moocore():
    try:
        import moocore
    except ImportError as e:
        raise ImportError(f"jaxuav.pareto needs moocore: {MOOCORE_HINT}") from e
    return moocore


def _points(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"expected a (P, R) array of objective points, got shape {p.shape}")
    return p


def simplex_grid(points_per_edge: int, size: int = 3) -> np.ndarray:
    """Every weight vector (size,) with entries multiples of 1/(K-1) summing to 1,
    K = points_per_edge.

    Returns (P, size), P = C(K - 2 + size, size - 1): K=2 the corners, K=3 corners and edge
    midpoints (6 for size 3), K=5 15 points. Rows are in lexicographically descending order
    of their entries (so [1, 0, 0] first, [0, 0, 1] last).
    """
    k = points_per_edge
    if isinstance(k, bool) or not isinstance(k, numbers.Integral) or k < 2:
        raise ValueError(f"--weights-grid must be an integer >= 2 (points per simplex edge; "
                         f"2 gives only the corners), got {k!r}")
    if isinstance(size, bool) or not isinstance(size, numbers.Integral) or size < 1:
        raise ValueError(f"size must be an integer >= 1, got {size!r}")
    n = int(k) - 1

    def compositions(total: int, parts: int):
        if parts == 1:
            yield (total,)
            return
        for first in range(total, -1, -1):
            for rest in compositions(total - first, parts - 1):
                yield (first, *rest)

    return np.array(list(compositions(n, int(size))), dtype=np.float64) / n


def nondominated(points) -> np.ndarray:
    """Boolean mask (P,) of the points of a (P, R) set that no other point dominates (maximising).

    Exact duplicates of a non-dominated point are all kept (all True), so the mask does not
    depend on the order of the rows.
    """
    p = _points(points)
    if len(p) == 0:
        return np.zeros(0, dtype=bool)
    return np.asarray(_moocore().is_nondominated(p, maximise=True, keep_weakly=True), dtype=bool)


@dataclasses.dataclass(frozen=True)
class Normalisation:
    """Per-objective min-max scaling: (points - lower) / (upper - lower), lower/upper (R,).

    An objective with upper == lower gets scale 1 (it is only shifted). The hypervolume
    reference point is -margin in every normalised objective.
    """

    lower: np.ndarray
    upper: np.ndarray
    margin: float = 0.1

    @classmethod
    def of(cls, *point_sets, margin: float = 0.1) -> Normalisation:
        """Bounds = elementwise min/max over the union of the given (P_i, R) sets."""
        sets = [_points(s) for s in point_sets]
        union = np.concatenate(sets, axis=0) if sets else np.zeros((0, 0))
        if union.size == 0:
            raise ValueError("Normalisation.of needs at least one non-empty point set")
        return cls(union.min(axis=0), union.max(axis=0), float(margin))

    def apply(self, points) -> np.ndarray:
        """(P, R) objective points -> (P, R) normalised ([0, 1] for points inside the bounds)."""
        lower, upper = np.asarray(self.lower, np.float64), np.asarray(self.upper, np.float64)
        scale = np.where(upper > lower, upper - lower, 1.0)
        return (_points(points) - lower) / scale


def hypervolume(points, norm: Normalisation) -> float:
    """Hypervolume (maximising) of the normalised (P, R) points from ref = (-norm.margin,) * R.

    Empty input gives 0.0; points not better than the reference in every objective add nothing.
    """
    p = _points(points)
    if len(p) == 0:
        return 0.0
    ref = np.full(p.shape[1], -float(norm.margin))
    return float(_moocore().hypervolume(norm.apply(p), ref=ref, maximise=True))


def expected_utility(weights, objectives) -> float:
    """Mean over p of weights[p] . objectives[p]; both (P, R) (a policy flown at each weight)."""
    w, j = _points(weights), _points(objectives)
    if w.shape != j.shape or len(w) == 0:
        raise ValueError(f"weights {w.shape} and objectives {j.shape} must be equal, non-empty")
    return float(np.mean(np.sum(w * j, axis=1)))


def set_expected_utility(weights, points) -> float:
    """Mean over w of max over s of w . points[s]; weights (W, R), points (S, R)."""
    w, p = _points(weights), _points(points)
    if w.shape[1] != p.shape[1] or len(w) == 0 or len(p) == 0:
        raise ValueError(f"weights {w.shape} and points {p.shape} need the same R, non-empty")
    return float(np.mean(np.max(w @ p.T, axis=1)))


def plot_front(sets: dict, path_2d, path_3d, names=("time", "safety", "coverage"), title: str = ""):
    """Draw labelled (P, 3) objective sets: 2D pairwise projections and a 3D scatter (PNGs).

    Each set has its own marker and colour; its points non-dominated within that set (in all
    three objectives) are filled, the others hollow.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = {label: _points(p) for label, p in sets.items()}
    for label, p in data.items():
        if p.shape[1] != 3:
            raise ValueError(f"plot_front draws 3 objectives; set {label!r} has shape {p.shape}")
    cmap, markers = plt.get_cmap("tab10"), "os^DvP*Xh<>"
    styles = {label: (cmap(i % 10), markers[i % len(markers)]) for i, label in enumerate(data)}
    front = {label: nondominated(p) for label, p in data.items()}
    axis = [f"J_{n} (episode return)" for n in names]

    def scatter(ax, label, cols):
        colour, marker = styles[label]
        p, nd = data[label], front[label]
        if nd.any():
            ax.scatter(*p[nd][:, cols].T, color=colour, marker=marker,
                       label=f"{label} (non-dominated)")
        if (~nd).any():
            ax.scatter(*p[~nd][:, cols].T, facecolors="none", edgecolors=colour, marker=marker,
                       label=f"{label} (dominated)")

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    for ax, (a, b) in zip(axes, [(0, 1), (0, 2), (1, 2)]):
        for label in data:
            scatter(ax, label, [a, b])
        ax.set_xlabel(axis[a])
        ax.set_ylabel(axis[b])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize="small")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(Path(path_2d), dpi=120)
    plt.close(fig)

    fig = plt.figure(figsize=(7.5, 6.5))
    ax = fig.add_subplot(projection="3d")
    for label in data:
        scatter(ax, label, [0, 1, 2])
    ax.set_xlabel(axis[0])
    ax.set_ylabel(axis[1])
    ax.set_zlabel(axis[2])
    ax.legend(fontsize="small")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(Path(path_3d), dpi=120)
    plt.close(fig)
