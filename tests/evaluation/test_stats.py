"""The statistics every report uses (`jaxuav.stats`): exact intervals for rare events, paired
tests on shared scenarios, Welch over seeds, Holm's adjustment."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sp

from jaxuav.stats import (Counts, compare_rates, counts_of, holm, mean_ci, paired, paired_counts,
                          rate, welch)


def test_a_rare_event_gets_an_exact_interval_inside_zero_one():
    # 1 crash in 4,000 UAV flights: Clopper-Pearson 95% is 0.0006% to 0.139%.
    r = rate(1, 4000)
    assert r["events"] == 1 and r["trials"] == 4000 and r["mean"] == 1 / 4000
    assert r["ci95"][0] == pytest.approx(6.33e-6, rel=0.01)
    assert r["ci95"][1] == pytest.approx(1.39e-3, rel=0.01)
    none = rate(0, 4000)
    assert none["ci95"][0] == 0.0 and 0 < none["ci95"][1] < 1e-3  # the "rule of three"
    assert rate(4000, 4000)["ci95"][1] == 1.0
    with pytest.raises(ValueError, match="events <= trials"):
        rate(5, 4)


def test_counts_from_fractions_and_their_rate():
    c = counts_of(np.array([0.25, 0.0, 0.5], np.float32), 4)  # of 4 UAVs each
    assert c.events.tolist() == [1, 0, 2]
    assert c.rate()["events"] == 3 and c.rate()["trials"] == 12


def test_the_paired_difference_is_the_t_interval_of_the_differences():
    rng = np.random.default_rng(0)
    a = rng.normal(1.0, 1.0, 200)
    b = a - 0.1 + rng.normal(0.0, 0.05, 200)  # shared scenario noise cancels
    d = paired(a, b)
    ci = sp.ttest_rel(a, b).confidence_interval(0.95)
    assert d["mean"] == pytest.approx(0.1, abs=0.01)
    assert d["ci95"] == pytest.approx([ci.low, ci.high])
    assert d["ci95"][0] > 0  # while the two means' own intervals overlap
    assert mean_ci(a)["ci95"][0] < mean_ci(b)["ci95"][1]
    with pytest.raises(ValueError, match="matched"):
        paired(a, b[:-1])


def test_the_sign_test_on_rare_paired_counts():
    a = Counts(np.array([1] * 9 + [0] * 991), 4)
    b = Counts(np.zeros(1000, np.int64), 4)
    t = paired_counts(a, b)
    assert (t["a_more"], t["b_more"]) == (9, 0)
    assert t["p_a_more"] == pytest.approx(0.5 ** 9)
    assert t["p"] == pytest.approx(2 * 0.5 ** 9)
    assert t["p_a_fewer"] == 1.0
    same = paired_counts(b, b)
    assert same["p"] == 1.0 and same["p_a_fewer"] == 1.0  # no scenario differs
    # Where one crash of each lands in the same episode, that episode says nothing.
    both = Counts(np.array([1, 0, 0]), 4)
    assert paired_counts(both, both)["a_more"] == 0


def test_fisher_on_two_rates_from_different_flights():
    # The audit's cases: 1 of 4,000 against 2 of 4,000 is nowhere near a difference; 1 of
    # 8,000 against 6 of 8,000 is not shown either (two-sided p = 0.125).
    assert compare_rates(rate(1, 4000), rate(2, 4000))["p"] == pytest.approx(1.0)
    t = compare_rates(rate(1, 8000), rate(6, 8000))
    assert t["p"] == pytest.approx(0.125, abs=0.001)
    assert t["p_a_fewer"] == pytest.approx(t["p"] / 2, rel=0.01) and t["p_a_more"] > 0.99
    # 0 of 40,000 against 30 of 40,000: fewer, clearly, and one-sided in the right direction.
    clear = compare_rates(rate(0, 40000), rate(30, 40000))
    assert clear["p_a_fewer"] < 1e-6 and clear["p_a_more"] == pytest.approx(1.0)


def test_welch_matches_its_formula_and_needs_two_of_each():
    a, b = np.array([1.0, 2.0, 4.0, 3.5]), np.array([0.5, 1.0, 0.2])
    d = welch(a, b)
    va, vb = a.var(ddof=1) / 4, b.var(ddof=1) / 3
    dof = (va + vb) ** 2 / (va ** 2 / 3 + vb ** 2 / 2)
    half = sp.t.ppf(0.975, dof) * np.sqrt(va + vb)
    assert d["mean"] == pytest.approx(a.mean() - b.mean())
    assert d["ci95"] == pytest.approx([d["mean"] - half, d["mean"] + half])
    assert welch(a, b[:1]) is None


def test_holm_steps_down():
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])


def test_mean_ci_is_students_t_over_independent_samples():
    ci = mean_ci([1.0, 2.0, 3.0])
    assert ci["mean"] == pytest.approx(2.0) and ci["n"] == 3
    lo, hi = ci["ci95"]
    assert lo < 2.0 < hi
    assert (hi - lo) / 2 == pytest.approx(4.303 / math.sqrt(3), abs=1e-3)
    assert mean_ci([5.0]) == {"mean": 5.0, "ci95": [5.0, 5.0], "n": 1}
    with pytest.raises(ValueError):
        mean_ci([1.0, float("nan")])
