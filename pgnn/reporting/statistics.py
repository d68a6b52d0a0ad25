"""Statistics over seeds: bootstrap confidence intervals, paired ratios and differences, the Wilcoxon signed-rank test.

Pure functions on plain numbers (numpy only). Every random draw comes from a generator seeded
with :data:`BOOTSTRAP_SEED`, so a report built twice from the same runs prints the same intervals.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import numpy as np

CONFIDENCE = 0.95  # every interval in the report is a 95 % interval
ALPHA = 0.05  # the Wilcoxon test's level in :func:`is_resolved`
# Bootstrap resamples: the Monte Carlo standard error of a 2.5 % quantile is then about 0.7 % of the
# CI's width (for a normal bootstrap distribution), well below the 3 significant digits printed.
N_RESAMPLES = 10_000
BOOTSTRAP_SEED = 20_240_501  # fixed, so the report is reproducible


@dataclasses.dataclass(frozen=True)
class Interval:
    """A closed interval ``[low, high]``."""

    low: float
    high: float

    def excludes(self, value: float) -> bool:
        """Whether ``value`` lies outside the interval."""
        return value < self.low or value > self.high


@dataclasses.dataclass(frozen=True)
class PairedRatio:
    """Geometric-mean ratio numerator / denominator over pairs, its bootstrap CI and Wilcoxon p.

    ``ratio`` and ``p_value`` are None without pairs; ``ci`` is None with fewer than two.
    """

    ratio: float | None
    ci: Interval | None
    p_value: float | None
    n: int


@dataclasses.dataclass(frozen=True)
class PairedDifference:
    """Mean of the paired differences ``x - y`` over pairs, its bootstrap CI and Wilcoxon p.

    As :class:`PairedRatio`: ``difference`` and ``p_value`` are None without pairs; ``ci`` is None with fewer than two.
    """

    difference: float | None
    ci: Interval | None
    p_value: float | None
    n: int


def bootstrap_mean_ci(
    values: Sequence[float],
    *,
    confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> Interval | None:
    """Percentile bootstrap confidence interval of the mean.

    Resamples ``values`` with replacement ``n_resamples`` times and takes the
    ``(1 - confidence) / 2`` and ``(1 + confidence) / 2`` quantiles (numpy's linear
    interpolation) of the resampled means. The interval is clipped to ``[min, max]`` of the
    values, where every resampled mean lies anyway: a constant sample gives exactly that
    constant, without rounding noise from summing.

    With few values the percentile bootstrap is too narrow: with 3 it is the sample's range
    (each extreme is resampled three times with probability 1/27 > 2.5 %), which holds the
    true mean less often than 95 % of the time. Read it as a description of the seeds'
    spread, and see :func:`is_resolved` for why a verdict also needs the Wilcoxon test.

    Args:
        values: the sample, e.g. one metric over seeds.
        confidence: coverage asked for, in (0, 1).
        n_resamples: number of bootstrap resamples.
        seed: seed of the resampling generator.

    Returns:
        The interval, or None for fewer than two values (one value has no spread to resample).
    """
    if not 0 < confidence < 1:
        raise ValueError(f"confidence={confidence} is invalid: give a coverage between 0 and 1, e.g. 0.95")
    x = np.asarray(values, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"values must be one-dimensional, got shape {x.shape}")
    if n_resamples < 1:
        raise ValueError(f"n_resamples={n_resamples} is invalid: give at least 1 (the report uses {N_RESAMPLES})")
    if x.size < 2:
        return None
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(n_resamples, x.size))].mean(axis=1)
    tail = (1 - confidence) / 2
    low, high = np.clip(np.quantile(means, [tail, 1 - tail]), x.min(), x.max())
    return Interval(float(low), float(high))


def wilcoxon_signed_rank(x: Sequence[float], y: Sequence[float] | None = None) -> float:
    """Two-sided p-value of the Wilcoxon signed-rank test that the differences ``x - y`` centre on 0.

    Zero differences are dropped before ranking (Wilcoxon's convention; Pratt's variant would
    rank them). The others are ranked by absolute value, tied absolute values (exactly equal)
    getting the average of their ranks. The statistic is W+, the sum of the ranks of the
    positive differences, and its null distribution is exact: every one of the 2^n sign
    assignments of the (average) ranks is equally likely, counted by dynamic programming over
    the sums of doubled ranks (integers, also with half ranks). With ties this is the exact
    permutation distribution given the tie pattern, not a normal approximation. The two-sided
    p-value is the probability of a W+ at least as far from its mean n(n+1)/4 as the observed
    one; the distribution is symmetric about that mean.

    The probabilities are multiples of 2^-n, held exactly in float64 up to n = 53 and to
    double precision beyond; the work is O(n^3), about 2 s at n = 1000. With no non-zero
    difference the p-value is 1. The smallest p-value n pairs can give is 2 / 2^n
    (:func:`smallest_p_value`).

    Args:
        x: the first sample, or the differences when ``y`` is None.
        y: the second sample, paired with ``x`` element by element.

    Returns:
        The two-sided p-value, in (0, 1].
    """
    d = np.asarray(x, dtype=float) if y is None else np.asarray(x, dtype=float) - np.asarray(y, dtype=float)
    if d.ndim != 1:
        raise ValueError(f"the paired samples must be one-dimensional and of equal length, got shape {d.shape}")
    if not np.all(np.isfinite(d)):
        raise ValueError("the differences must be finite (no NaN or inf)")
    d = d[d != 0]
    doubled = _doubled_average_ranks(np.abs(d))
    total = int(doubled.sum())  # n(n+1): the doubled ranks always sum to twice 1 + ... + n
    probability = np.zeros(total + 1)  # of each sum of the positive doubled ranks, under the null
    probability[0] = 1.0
    for r in doubled:  # each rank positive or negative with probability 1/2
        shifted = np.zeros_like(probability)
        shifted[r:] = probability[: total + 1 - r]
        probability = 0.5 * (probability + shifted)
    observed = int(doubled[d > 0].sum())
    distance = np.abs(2 * np.arange(total + 1) - total)  # twice |W+ - mean|, integers
    return float(min(1.0, probability[distance >= abs(2 * observed - total)].sum()))


def smallest_p_value(n: int) -> float:
    """The smallest two-sided Wilcoxon p-value ``n`` non-zero paired differences can give: 2 / 2^n.

    Only "all positive" and "all negative" reach it, with or without ties. Below 6 pairs it is
    above 0.05: 5 seeds (or fewer) can never give p < 0.05.
    """
    return min(1.0, 2.0 ** (1 - n))


def geometric_mean_ratio(
    numerator: Sequence[float],
    denominator: Sequence[float],
    *,
    confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> PairedRatio:
    """Geometric mean of the paired ratios ``numerator[i] / denominator[i]``, its bootstrap CI, Wilcoxon p.

    Geometric, i.e. ``exp(mean(log ratio))``, because ratios are multiplicative: 2 and 0.5 are
    equal and opposite changes, and average to 1 geometrically but to 1.25 arithmetically; the
    geometric mean of a / b is exactly the reciprocal of that of b / a, so the report's
    direction (FFNN / PGNN or PGNN / FFNN) does not change the verdict; and an MSE that varies
    by orders of magnitude across seeds does not let one seed dominate. The CI is the
    percentile bootstrap CI of the mean log ratio (:func:`bootstrap_mean_ci`, resampling whole
    pairs), mapped back by exp. The p-value is :func:`wilcoxon_signed_rank` on the log ratios,
    so the test and the interval look at the same scale-free quantity.

    Args:
        numerator: one value per pair, > 0.
        denominator: the paired values, > 0, in the same order.
        confidence: coverage of the interval.
        n_resamples: bootstrap resamples.
        seed: seed of the resampling generator.

    Raises:
        ValueError: the samples differ in length, or a value is not a finite positive number.
    """
    a, b = _paired_samples(numerator, denominator)
    if not (np.all(a > 0) and np.all(b > 0)):
        raise ValueError("a ratio needs finite values > 0 on both sides of every pair")
    if a.size == 0:
        return PairedRatio(None, None, None, 0)
    logs = np.log(a) - np.log(b)
    ci = bootstrap_mean_ci(logs, confidence=confidence, n_resamples=n_resamples, seed=seed)
    return PairedRatio(
        ratio=math.exp(float(logs.mean())),
        ci=Interval(math.exp(ci.low), math.exp(ci.high)) if ci else None,
        p_value=wilcoxon_signed_rank(logs),
        n=int(a.size),
    )


def mean_difference(
    x: Sequence[float],
    y: Sequence[float],
    *,
    confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> PairedDifference:
    """Mean of the paired differences ``x[i] - y[i]``, its bootstrap CI (:func:`bootstrap_mean_ci`, resampling
    whole pairs) and :func:`wilcoxon_signed_rank` on the differences.

    For quantities on an additive scale that may be 0 on either side (a fraction of trajectories, a penetration
    depth), where :func:`geometric_mean_ratio` has no ratio.

    Raises:
        ValueError: the samples differ in length, or a value is not finite.
    """
    a, b = _paired_samples(x, y)
    if a.size == 0:
        return PairedDifference(None, None, None, 0)
    d = a - b
    ci = bootstrap_mean_ci(d, confidence=confidence, n_resamples=n_resamples, seed=seed)
    return PairedDifference(float(d.mean()), ci, wilcoxon_signed_rank(d), int(d.size))


def _paired_samples(x: Sequence[float], y: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """``x`` and ``y`` as float arrays, checked: one-dimensional, of equal length, finite."""
    a, b = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired samples must be one-dimensional and of equal length, got {a.shape} and {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("paired samples need finite values on both sides of every pair")
    return a, b


def is_resolved(comparison: PairedRatio | PairedDifference, *, alpha: float = ALPHA) -> bool:
    """Whether a paired comparison is resolved: its CI excludes no change (a ratio of 1, a difference of 0) *and*
    Wilcoxon p < ``alpha``.

    Both, because with a handful of seeds the percentile bootstrap alone is too eager: with
    3 seeds its interval is the range of the per-seed ratios, so three ratios below 1 would
    "exclude 1" although three seeds can give no p-value below 0.25. Requiring the rank test
    too means a resolved comparison needs at least 6 seeds all pointing the same way, or more
    seeds mostly pointing that way.
    """
    if comparison.ci is None or comparison.p_value is None:
        return False
    no_change = 1.0 if isinstance(comparison, PairedRatio) else 0.0
    return comparison.ci.excludes(no_change) and comparison.p_value < alpha


def is_resolved_after_holm(
    comparison: PairedRatio | PairedDifference | None, holm_p: float | None, *, alpha: float = ALPHA
) -> bool:
    """Resolved (:func:`is_resolved`; None: no comparison) and still p < ``alpha`` after Holm's adjustment
    (``holm_p``, :func:`holm_adjust` over the table's comparisons; None: not adjusted)."""
    return comparison is not None and is_resolved(comparison, alpha=alpha) and holm_p is not None and holm_p < alpha


def holm_adjust(p_values: Sequence[float | None]) -> list[float | None]:
    """Holm's step-down adjustment of p-values for testing them all (None stays None and is not counted).

    With m p-values sorted ascending, the k-th (0-based) becomes ``max_{j <= k} min(1, (m - j) p_(j))``;
    comparing the adjusted values with alpha controls the chance of any false "resolved" among the m at alpha.
    """
    present = [(p, i) for i, p in enumerate(p_values) if p is not None]
    m = len(present)
    adjusted: list[float | None] = [None] * len(p_values)
    running = 0.0
    for rank, (p, i) in enumerate(sorted(present)):
        running = max(running, min(1.0, (m - rank) * p))
        adjusted[i] = running
    return adjusted


def holm_adjust_each(p_values: Sequence[Mapping[str, float | None]]) -> list[dict[str, float | None]]:
    """:func:`holm_adjust` over every p-value of every entry at once (a table's rows, each with its metrics' p):
    each entry's p-values, adjusted for the number of them in all, under the same keys."""
    flat = [(i, key) for i, entry in enumerate(p_values) for key in entry]
    adjusted = holm_adjust([p_values[i][key] for i, key in flat])
    out: list[dict[str, float | None]] = [{} for _ in p_values]
    for (i, key), p in zip(flat, adjusted, strict=True):
        out[i][key] = p
    return out


def describe(
    comparison: PairedRatio,
    *,
    numerator: str = "FFNN",
    denominator: str = "PGNN",
    alpha: float = ALPHA,
) -> str:
    """The comparison in words, e.g. ``PGNN lower (FFNN / PGNN 1.8 [1.5, 2.2], p = 0.0312, 6 seeds)``.

    ``<model> lower`` names the model with the lower value when :func:`is_resolved`,
    ``not resolved`` otherwise; with too few seeds for the test ever to reach ``alpha`` it says so.
    """
    short = verdict(comparison, numerator=numerator, denominator=denominator, alpha=alpha)
    if comparison.ratio is None or comparison.p_value is None:
        return short
    seeds = f"{comparison.n} seed{'s' if comparison.n != 1 else ''}"
    body = f"{numerator} / {denominator} {format_estimate(comparison.ratio, comparison.ci, 3)}"
    body += f", p = {comparison.p_value:.3g}, {seeds}"
    if short == "not resolved" and smallest_p_value(comparison.n) >= alpha:
        body += f"; {seeds} cannot give p < {alpha:g}"
    return f"{short} ({body})"


def verdict(
    comparison: PairedRatio, *, numerator: str = "FFNN", denominator: str = "PGNN", alpha: float = ALPHA
) -> str:
    """``<denominator> lower``, ``<numerator> lower``, ``not resolved`` (:func:`is_resolved`) or ``no paired seeds``."""
    if comparison.ratio is None:
        return "no paired seeds"
    if not is_resolved(comparison, alpha=alpha):
        return "not resolved"
    return f"{denominator if comparison.ratio > 1 else numerator} lower"


def format_estimate(value: float | None, ci: Interval | None, digits: int = 4) -> str:
    """``value [low, high]``: ``digits`` significant digits for the value, one fewer (at least 3) for the bounds.

    No interval (a single value) shows the value alone; no value shows ``—``.
    """
    if value is None:
        return "—"
    if ci is None:
        return format_number(value, digits)
    bound = digits - 1 if digits > 3 else digits
    return f"{format_number(value, digits)} [{format_number(ci.low, bound)}, {format_number(ci.high, bound)}]"


def format_number(value: float, digits: int) -> str:
    """``value`` to ``digits`` significant digits, positional between 1e-4 and 1e6 (``1140``, not ``1.14e+03``)."""
    rounded = float(f"{value:.{digits}g}")
    if rounded == 0 or 1e-4 <= abs(rounded) < 1e6:
        return np.format_float_positional(rounded, trim="-")
    return f"{value:.{digits}g}"


def _doubled_average_ranks(magnitudes: np.ndarray) -> np.ndarray:
    """Twice the average ranks (1-based) of ``magnitudes``: integers, ties sharing the mean of their ranks."""
    order = np.argsort(magnitudes, kind="stable")
    sorted_values = magnitudes[order]
    doubled = np.empty(magnitudes.size, dtype=np.int64)
    start = 0
    while start < magnitudes.size:
        end = start
        while end + 1 < magnitudes.size and sorted_values[end + 1] == sorted_values[start]:
            end += 1
        doubled[order[start : end + 1]] = (start + 1) + (end + 1)  # twice the mean of ranks start+1 .. end+1
        start = end + 1
    return doubled
