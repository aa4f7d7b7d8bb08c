"""motionlearn.report.stats against independent references: scipy's own t tests and their confidence intervals
(ttest_rel, ttest_ind with equal_var=False), a Welch interval worked by hand, and exact enumeration of the
signed-rank statistic for the paired p-value."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import stats as sp

from motionlearn.report.stats import FEW, PAIRED_TEST, UNPAIRED_TEST, compare_samples, paired_stats, welch_stats


def test_welch_by_hand():
    # a = [1, 2, 3] (mean 2, var 1), b = [2, 4, 6, 8] (mean 5, var 20/3): se^2 = 1/3 + 5/3 = 2
    # dof = 2^2 / ((1/3)^2 / 2 + (5/3)^2 / 3) = 4 / (1/18 + 25/27) = 4 / (53/54) = 216/53
    st = welch_stats([1, 2, 3], [2, 4, 6, 8])
    dof = 216 / 53
    half = sp.t.ppf(0.975, dof) * math.sqrt(2)
    assert st["diff"] == pytest.approx(3.0)
    assert st["ci95"] == pytest.approx([3.0 - half, 3.0 + half])
    assert st["p"] == pytest.approx(2 * sp.t.sf(3 / math.sqrt(2), dof))
    assert st["n"] == [3, 4]


@pytest.mark.parametrize("seed", range(5))
def test_welch_against_scipy(seed):
    rng = np.random.default_rng(seed)
    a, b = rng.normal(10, 2, size=7), rng.normal(12, 5, size=11)
    st = welch_stats(list(a), list(b))
    ref = sp.ttest_ind(b, a, equal_var=False)
    ci = ref.confidence_interval(0.95)
    assert st["p"] == pytest.approx(ref.pvalue, rel=1e-9)
    assert st["ci95"] == pytest.approx([ci.low, ci.high], rel=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_paired_interval_against_scipy(seed):
    rng = np.random.default_rng(100 + seed)
    a = rng.normal(50, 10, size=9)
    b = a + rng.normal(-3, 4, size=9)
    st = paired_stats(list(a), list(b))
    ci = sp.ttest_rel(b, a).confidence_interval(0.95)
    assert st["ci95"] == pytest.approx([ci.low, ci.high], rel=1e-9)
    assert st["diff"] == pytest.approx(float(np.mean(b - a)))


def test_paired_p_is_the_exact_signed_rank_distribution():
    d = [0.0, 1.0, 2.0, 4.0, 7.0, 3.0]
    a = [0.3, 3.5, 1.1, 9.0, 9.2, 2.0]  # 0.3, 2.5, -0.9, 5, 2.2, -1: distinct magnitudes
    diff = np.subtract(a, d)
    ranks = sp.rankdata(np.abs(diff))
    w_plus = ranks[diff > 0].sum()
    # every sign pattern equally likely under the null: the two-sided exact p by enumeration
    totals = [sum(r for r, s in zip(ranks, signs) if s) for signs in itertools.product([0, 1], repeat=len(d))]
    low = min(w_plus, ranks.sum() - w_plus)
    exact = 2 * sum(t <= low for t in totals) / len(totals)
    assert compare_samples(d, a, paired=True)["p"] == pytest.approx(min(1.0, exact))


def test_compare_samples_names_its_test_and_warns_below_few():
    paired = compare_samples([1, 2, 3, 4, 5], [2, 2, 4, 5, 7], paired=True)
    assert paired["test"] == PAIRED_TEST and paired["paired"] and paired["n"] == 5 and paired["warning"] is None
    welch = compare_samples([1, 2, 3], [2, 2, 4, 5, 7], paired=False)
    assert welch["test"] == UNPAIRED_TEST and not welch["paired"] and welch["n"] == 3
    assert welch["warning"] is not None and f"< {FEW}" in welch["warning"]


def test_edge_cases_stay_numbers_or_null():
    # non-finite values dropped (pairwise where paired)
    dropped = compare_samples([1.0, None, float("nan"), 2.0, 3.0], [2.0, 5.0, 1.0, 4.0, 6.0], paired=True)
    assert dropped["n"] == 3 and dropped["difference"] == pytest.approx((1 + 2 + 3) / 3)
    # constant samples: a zero-width interval, not 1e-17 noise
    const = welch_stats([-0.05] * 6, [-0.04] * 6)
    assert const["ci95"] == [pytest.approx(0.01), pytest.approx(0.01)] and const["p"] == 0.0
    same = welch_stats([1.0] * 3, [1.0] * 3)
    assert same["ci95"] == [0.0, 0.0] and same["p"] == 1.0
    # one value a side: the difference, no interval, no test
    one = compare_samples([1.0], [3.0], paired=False)
    assert one["difference"] == 2.0 and one["ci95"] is None and one["p"] is None and one["warning"]
    empty = compare_samples([], [float("inf")], paired=False)
    assert empty["difference"] is None and empty["n"] == 0


def test_the_cli_names_the_same_tests_and_threshold():
    """services/cli_analysis keeps copies (its start-up does not load the science): they must agree."""
    from services.cli import analysis as cli_analysis

    assert cli_analysis.FEW == FEW and set(cli_analysis.TEST_MARKS) == {PAIRED_TEST, UNPAIRED_TEST}
