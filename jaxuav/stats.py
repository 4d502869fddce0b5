"""Every interval and test jaxuav reports, in one place, on scipy.stats.

Which to use where:
  - a mean over independent samples (per-seed scores; per-episode returns of one policy):
    `mean_ci`, Student-t;
  - a rate of events (UAVs crashed or at target, teams complete): `rate`, the exact
    Clopper-Pearson interval, with the count and the number of trials beside it (a normal
    interval over per-episode fractions goes below zero for rare events);
  - two policies or planners flown on the same scenarios: `paired` (mean of the per-scenario
    differences, Student-t) and, for counts of rare events, `paired_counts` (exact sign test
    over the scenarios where the two differ: McNemar's test where each scenario holds one
    trial);
  - two rates of events from different flights (e.g. pooled over seeds against a planner's):
    `compare_rates`, Fisher's exact test;
  - two groups of independent seeds: `welch`;
  - several comparisons of one family (e.g. one per team size): `holm` adjusts their p-values.
A "level" verdict needs a paired interval that contains zero (`verdict`).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
from scipy import stats

LEVEL = 0.95


def mean_ci(values) -> dict:
    """{"mean", "ci95": [lo, hi], "n"}: Student-t 95% interval of the mean of independent
    samples (n = 1: zero width)."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0 or np.isnan(v).any():
        raise ValueError(f"mean_ci needs non-empty values without NaN, got {v.tolist()[:8]}")
    mean, n = float(v.mean()), int(v.size)
    sd = float(v.std(ddof=1)) if n > 1 else 0.0
    half = 0.0 if n == 1 or sd == 0 else float(stats.t.ppf(0.5 + LEVEL / 2, n - 1) * sd
                                               / np.sqrt(n))
    return {"mean": mean, "ci95": [mean - half, mean + half], "n": n}


def rate(events: int, trials: int) -> dict:
    """{"mean", "ci95", "events", "trials"}: events / trials with its exact (Clopper-Pearson)
    95% interval, which never leaves [0, 1]."""
    events, trials = int(events), int(trials)
    if trials < 1 or not 0 <= events <= trials:
        raise ValueError(f"rate needs 0 <= events <= trials and trials >= 1, got {events} of "
                         f"{trials}")
    return {"mean": events / trials, "ci95": list(_exact_interval(events, trials)),
            "events": events, "trials": trials}


@functools.lru_cache(maxsize=65536)
def _exact_interval(events: int, trials: int) -> tuple[float, float]:
    """The Clopper-Pearson interval, once per (events, trials): a report asks for the same
    counts many times over, and each is two root searches."""
    ci = stats.binomtest(events, trials).proportion_ci(LEVEL, method="exact")
    return float(ci.low), float(ci.high)


class Counts(NamedTuple):
    """Per-scenario event counts (E,) out of `per_scenario` trials each (e.g. UAVs crashed
    in each episode, of N UAVs): what `rate` and `paired_counts` take."""

    events: np.ndarray
    per_scenario: int

    def rate(self) -> dict:
        return rate(int(np.sum(self.events)), len(self.events) * self.per_scenario)


def counts_of(fraction, per_scenario: int) -> Counts:
    """Counts from per-scenario fractions (E,) of per_scenario trials (rounded: the fractions
    are counts / per_scenario in float32)."""
    f = np.asarray(fraction, np.float64)
    return Counts(np.rint(f * per_scenario).astype(np.int64), int(per_scenario))


def paired(a, b) -> dict:
    """Mean of a - b over matched samples (the same scenarios) with its Student-t 95%
    interval; a, b (E,)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape:
        raise ValueError(f"paired needs matched samples, got shapes {a.shape} and {b.shape}")
    return mean_ci(a - b)


def paired_counts(a: Counts, b: Counts) -> dict:
    """Exact paired test of two counts of events on the same scenarios (e.g. crashes of a
    policy and of a planner, episode by episode): the sign test over the scenarios where the
    counts differ. Returns "a_more"/"b_more" (scenarios where one had more events), "p"
    (two-sided), "p_a_fewer" and "p_a_more" (one-sided: a has fewer / more events than b)."""
    if a.events.shape != b.events.shape:
        raise ValueError(f"paired_counts needs the same scenarios, got {a.events.shape} and "
                         f"{b.events.shape}")
    a_more = int(np.sum(a.events > b.events))
    b_more = int(np.sum(a.events < b.events))
    n = a_more + b_more
    def p(alternative):
        return float(stats.binomtest(a_more, n, alternative=alternative).pvalue) if n else 1.0

    return {"a_more": a_more, "b_more": b_more, "p": p("two-sided"), "p_a_fewer": p("less"),
            "p_a_more": p("greater")}


def compare_rates(a: dict, b: dict) -> dict:
    """Fisher's exact test of two rates (`rate` dicts) from independent trials: "p" (two-sided),
    "p_a_fewer" and "p_a_more" (one-sided: a's rate is below / above b's). It treats every
    trial as independent; where trials share scenarios, `paired_counts` is the sharper test."""
    table = [[a["events"], a["trials"] - a["events"]], [b["events"], b["trials"] - b["events"]]]
    def p(alternative):
        return float(stats.fisher_exact(table, alternative=alternative).pvalue)

    return {"p": p("two-sided"), "p_a_fewer": p("less"), "p_a_more": p("greater")}


def welch(a, b) -> dict | None:
    """Mean of a - mean of b for independent groups (e.g. seeds of two configurations) with
    Welch's 95% interval; None with fewer than 2 of each."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if len(a) < 2 or len(b) < 2:
        return None
    test = stats.ttest_ind(a, b, equal_var=False)
    ci = test.confidence_interval(LEVEL)
    diff = float(a.mean() - b.mean())
    low, high = (diff, diff) if not np.isfinite(ci.low) else (float(ci.low), float(ci.high))
    return {"mean": diff, "ci95": [low, high], "n": [len(a), len(b)]}


def holm(pvalues) -> list[float]:
    """Holm's step-down adjustment of a family of p-values (in their order): reject the k-th
    smallest at level alpha where every adjusted p up to it is <= alpha. scipy.stats offers
    only the false-discovery-rate adjustments, so it is written here."""
    p = np.asarray(pvalues, np.float64)
    order = np.argsort(p)
    adjusted = np.minimum(1.0, np.maximum.accumulate(p[order] * (len(p) - np.arange(len(p)))))
    out = np.empty_like(p)
    out[order] = adjusted
    return out.tolist()


def verdict(d: dict | None, better: str, worse: str, same: str = "no clear difference") -> str:
    """Words for a difference interval: better if it lies above 0, worse if below, `same`
    (e.g. "level", for a paired interval) if it contains 0."""
    if d is None:
        return "not enough seeds"
    lo, hi = d["ci95"]
    return better if lo > 0 else worse if hi < 0 else same
