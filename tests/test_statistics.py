"""pgnn.reporting.statistics against values worked out by hand, from a textbook table, or by brute force."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from helpers.statistics import brute_force_wilcoxon

from pgnn.reporting.statistics import (
    Interval,
    PairedRatio,
    bootstrap_mean_ci,
    describe,
    format_estimate,
    geometric_mean_ratio,
    holm_adjust,
    is_resolved,
    is_resolved_after_holm,
    mean_difference,
    smallest_p_value,
    verdict,
    wilcoxon_signed_rank,
)

# --- Wilcoxon signed-rank ---


def test_five_positive_differences_give_the_exact_two_sided_p_2_over_32():
    assert wilcoxon_signed_rank([0.3, 1.2, 0.7, 2.0, 0.1]) == 2 / 32
    assert wilcoxon_signed_rank([-0.3, -1.2, -0.7, -2.0, -0.1]) == 2 / 32
    assert wilcoxon_signed_rank([1.3, 2.2, 1.7, 3.0, 1.1], [1, 1, 1, 1, 1]) == 2 / 32  # paired form: x - y


def test_zero_differences_are_dropped():
    assert wilcoxon_signed_rank([0, 0.3, 1.2, 0.7, 2.0, 0.1, 0]) == 2 / 32  # n = 5 after dropping the zeros
    assert wilcoxon_signed_rank([0.0, 0.0, 0.0]) == 1.0  # no difference at all: no evidence
    assert wilcoxon_signed_rank([]) == 1.0


def test_a_tied_case_worked_by_hand():
    # d = 1, -2, 2, 3: |d| ranks 1, 2.5, 2.5, 4 (the two 2s share ranks 2 and 3); W+ = 1 + 2.5 + 4 = 7.5.
    # The 16 subset sums of {1, 2.5, 2.5, 4}: 0 1 2.5 2.5 3.5 3.5 4 5 5 6 6.5 6.5 7.5 7.5 9 10. Mean 5, so
    # |W+ - 5| >= 2.5 for 0, 1, 2.5, 2.5 and 7.5, 7.5, 9, 10: 8 of 16.
    assert wilcoxon_signed_rank([1, -2, 2, 3]) == 8 / 16
    # d = 1, 1, 1, -4: ranks 2, 2, 2, 4 (three 1s share ranks 1-3); W+ = 6, mean 5. Every subset sum of
    # {2, 2, 2, 4} is even, so |W+ - 5| >= 1 for all 16 sign assignments.
    assert wilcoxon_signed_rank([1, 1, 1, -4]) == 1.0


@pytest.mark.parametrize(("n", "critical"), [(6, 0), (7, 2), (8, 3), (9, 5), (10, 8), (12, 13), (15, 25)])
def test_critical_values_of_the_textbook_table(n, critical):
    """The standard table of two-sided α = 0.05 critical values of T = min(W+, W-): T <= critical rejects."""

    def p_for_t(t: int) -> float:  # differences 1..n with the ranks summing to t negative (a subset exists)
        negative = _ranks_summing_to(t, n)
        return wilcoxon_signed_rank([-r if r in negative else r for r in range(1, n + 1)])

    assert p_for_t(critical) <= 0.05 < p_for_t(critical + 1)


def _ranks_summing_to(t: int, n: int) -> set[int]:
    chosen, left = set(), t
    for r in range(n, 0, -1):  # greedy from the largest rank: any 0 <= t <= n(n+1)/2 is reachable
        if r <= left:
            chosen.add(r)
            left -= r
    assert left == 0
    return chosen


def test_the_exact_p_matches_brute_force_enumeration_with_and_without_ties():
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 6, 9, 11):
        for _ in range(4):
            untied = rng.normal(size=n).tolist()
            tied = rng.integers(-3, 4, size=n).astype(float).tolist()  # ties and zeros, often
            for d in (untied, tied):
                assert wilcoxon_signed_rank(d) == pytest.approx(brute_force_wilcoxon(d), abs=1e-12), d


def test_for_many_pairs_the_exact_p_approaches_the_normal_approximation():
    rng = np.random.default_rng(3)
    for shift in (0.0, 0.3, 0.6):
        d = rng.normal(shift, 1.0, size=60)
        ranks = np.argsort(np.argsort(np.abs(d))) + 1  # no ties in continuous draws
        n, w = d.size, ranks[d > 0].sum()
        z = (abs(w - n * (n + 1) / 4) - 0.5) / math.sqrt(n * (n + 1) * (2 * n + 1) / 24)  # continuity corrected
        assert wilcoxon_signed_rank(d) == pytest.approx(math.erfc(z / math.sqrt(2)), abs=2e-3)


def test_the_smallest_p_value():
    assert smallest_p_value(5) == 0.0625 and smallest_p_value(6) == 0.03125 and smallest_p_value(1) == 1.0
    assert wilcoxon_signed_rank([1.0, 1.0, 2.0, 2.0, 3.0, 3.0]) == smallest_p_value(6)  # ties do not lower it


def test_non_finite_differences_are_refused():
    with pytest.raises(ValueError, match="finite"):
        wilcoxon_signed_rank([1.0, float("nan")])


# --- bootstrap CI of the mean ---


def test_the_ci_of_a_constant_sample_is_that_constant():
    assert bootstrap_mean_ci([0.1, 0.1, 0.1]) == Interval(0.1, 0.1)
    assert bootstrap_mean_ci([2.5] * 17) == Interval(2.5, 2.5)


def test_one_value_or_none_has_no_interval():
    assert bootstrap_mean_ci([3.0]) is None and bootstrap_mean_ci([]) is None


def test_the_ci_is_reproducible_and_inside_the_sample_range():
    values = [0.3, 1.9, 0.4, 1.1, 0.8, 2.2, 0.5]
    ci = bootstrap_mean_ci(values)
    assert ci == bootstrap_mean_ci(values)  # fixed seed: the same report twice
    assert min(values) <= ci.low < np.mean(values) < ci.high <= max(values)


def test_with_three_values_the_ci_is_their_range():
    # each extreme is resampled three times with probability 1/27 > 2.5 %: the 2.5 % and 97.5 % quantiles are them
    assert bootstrap_mean_ci([1.0, 2.0, 4.0]) == Interval(1.0, 4.0)


def test_the_ci_matches_the_exact_bootstrap_distribution():
    """For n = 5 all 5^5 resamples are equally likely: their means' quantiles are the ideal percentile CI."""
    values = np.array([0.2, 1.5, 0.9, 3.1, 0.4])
    means = values[np.array(list(itertools.product(range(5), repeat=5)))].mean(axis=1)
    low, high = np.quantile(means, [0.025, 0.975])
    ci = bootstrap_mean_ci(values)
    width = high - low
    assert ci.low == pytest.approx(low, abs=0.03 * width) and ci.high == pytest.approx(high, abs=0.03 * width)


def test_the_ci_covers_the_true_mean_about_95_percent_of_the_time_and_shrinks_with_n():
    rng = np.random.default_rng(1)
    true_mean, trials = 3.0, 300
    widths = {}
    for n in (10, 40):
        covered, width = 0, []
        for _ in range(trials):
            ci = bootstrap_mean_ci(rng.normal(true_mean, 1.0, size=n), n_resamples=2_000)
            covered += ci.low <= true_mean <= ci.high
            width.append(ci.high - ci.low)
        assert 0.88 <= covered / trials <= 0.99, (n, covered)  # percentile bootstrap: slightly under 95 % at n = 10
        widths[n] = np.mean(width)
    assert widths[40] / widths[10] == pytest.approx(0.5, rel=0.15)  # ∝ 1/√n


def test_a_bad_confidence_is_refused():
    with pytest.raises(ValueError, match="confidence=95"):
        bootstrap_mean_ci([1.0, 2.0], confidence=95)


# --- paired ratios and the verdict ---


def test_the_ratio_is_the_geometric_mean_of_the_per_pair_ratios():
    r = geometric_mean_ratio([2.0, 1.0], [1.0, 2.0])  # ratios 2 and 0.5: geometrically no change (arithmetically 1.25)
    assert r.ratio == pytest.approx(1.0) and r.n == 2
    a, b = [3.0, 5.0, 2.0, 7.0, 4.0], [1.0, 2.0, 1.5, 2.0, 3.0]
    forward, backward = geometric_mean_ratio(a, b), geometric_mean_ratio(b, a)
    assert forward.ratio == pytest.approx(math.prod(x / y for x, y in zip(a, b, strict=True)) ** (1 / 5))
    assert backward.ratio == pytest.approx(1 / forward.ratio)  # the direction does not change the verdict
    assert backward.ci.low == pytest.approx(1 / forward.ci.high) and backward.ci.high == pytest.approx(
        1 / forward.ci.low
    )
    assert forward.p_value == backward.p_value == wilcoxon_signed_rank(np.log(a) - np.log(b))


def test_clearly_different_pairs_are_resolved():
    rng = np.random.default_rng(2)
    ffnn = rng.uniform(1.0, 3.0, size=8)
    pgnn = ffnn * 0.5 * np.exp(rng.normal(0, 0.05, size=8))  # PGNN's error half the FFNN's, seed by seed
    r = geometric_mean_ratio(ffnn, pgnn)
    assert r.ci.low > 1.0 and r.ratio == pytest.approx(2.0, rel=0.1) and r.p_value == 2 / 256
    assert is_resolved(r) and verdict(r) == "PGNN lower"
    assert describe(r).startswith("PGNN lower (FFNN / PGNN 2") and "p = 0.00781, 8 seeds)" in describe(r)
    assert verdict(geometric_mean_ratio(pgnn, ffnn), numerator="PGNN", denominator="FFNN") == "PGNN lower"


def test_resolved_after_holm_needs_the_comparison_resolved_and_its_adjusted_p_below_alpha():
    rng = np.random.default_rng(2)
    ffnn = rng.uniform(1.0, 3.0, size=8)
    clear = geometric_mean_ratio(ffnn, ffnn * 0.5 * np.exp(rng.normal(0, 0.05, size=8)))  # p = 2/256
    unclear = geometric_mean_ratio([1.0, 2.0, 1.5, 1.2, 0.9, 1.1, 1.3], [1.1, 1.8, 1.6, 1.1, 1.0, 1.0, 1.35])
    three = geometric_mean_ratio([2.0, 3.0, 2.5], [1.0, 1.2, 1.1])  # CI excludes 1, p = 0.25
    # Holm over 5 comparisons: the smallest p times 5, 0.0390625 < 0.05; over 7, 0.0546875 > 0.05
    assert is_resolved_after_holm(clear, holm_adjust([clear.p_value, 0.5, 0.6, 0.7, 0.8])[0])
    assert not is_resolved_after_holm(clear, holm_adjust([clear.p_value, *[0.5] * 6])[0])
    assert not is_resolved_after_holm(clear, None)  # not adjusted
    assert not is_resolved_after_holm(None, 0.001)  # no comparison
    assert not is_resolved_after_holm(unclear, 0.001) and not is_resolved_after_holm(three, 0.001)
    six = mean_difference([0.0] * 6, [0.75] * 6)  # a difference: every seed 0.75 apart, p = 2/64
    assert is_resolved_after_holm(six, 2 / 64) and not is_resolved_after_holm(six, 0.05)


def test_a_comparison_with_no_consistent_direction_is_not_resolved():
    r = geometric_mean_ratio([1.0, 2.0, 1.5, 1.2, 0.9, 1.1, 1.3], [1.1, 1.8, 1.6, 1.1, 1.0, 1.0, 1.35])
    assert r.ci.low < 1.0 < r.ci.high and r.p_value > 0.5
    assert not is_resolved(r) and describe(r).startswith("not resolved (FFNN / PGNN ")
    assert "cannot give" not in describe(r)  # 7 seeds could


def test_three_seeds_in_one_direction_are_not_resolved():
    r = geometric_mean_ratio([2.0, 3.0, 2.5], [1.0, 1.2, 1.1])  # ratios 2, 2.5, 2.27: the CI (their range) excludes 1
    assert r.ci.excludes(1.0) and r.p_value == 0.25 and not is_resolved(r)
    assert describe(r) == "not resolved (FFNN / PGNN 2.25 [2, 2.5], p = 0.25, 3 seeds; 3 seeds cannot give p < 0.05)"


def test_without_pairs_or_with_one():
    assert geometric_mean_ratio([], []) == PairedRatio(None, None, None, 0)
    assert describe(geometric_mean_ratio([], [])) == "no paired seeds"
    one = geometric_mean_ratio([2.0], [1.0])
    assert one.ratio == 2.0 and one.ci is None and one.p_value == 1.0 and not is_resolved(one)
    with pytest.raises(ValueError, match="> 0"):
        geometric_mean_ratio([1.0, 0.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="equal length"):
        geometric_mean_ratio([1.0, 2.0], [1.0])


def test_estimates_are_formatted_with_the_interval():
    assert format_estimate(0.0017823, Interval(0.00118, 0.002624)) == "0.001782 [0.00118, 0.00262]"
    assert format_estimate(2036.4, Interval(1137.0, 3190.0)) == "2036 [1140, 3190]"  # positional, not 1.14e+03
    assert format_estimate(0.0021, None) == "0.0021" and format_estimate(None, None) == "—"
