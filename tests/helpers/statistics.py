"""Statistics worked out the slow, obvious way, to check pgnn.reporting.statistics against."""

from __future__ import annotations

import itertools


def brute_force_wilcoxon(d: list[float]) -> float:
    """Two-sided p by listing all 2^n sign flips of the average ranks of |d|, zeros dropped (no DP)."""
    d = [v for v in d if v != 0]
    a = [abs(v) for v in d]
    ranks = [sum(u < v for u in a) + (sum(u == v for u in a) + 1) / 2 for v in a]  # average ranks, 1-based
    mean = sum(ranks) / 2
    observed = sum(r for r, v in zip(ranks, d, strict=True) if v > 0)
    flips = list(itertools.product((0, 1), repeat=len(d)))
    extreme = sum(abs(sum(r * s for r, s in zip(ranks, signs, strict=True)) - mean) >= abs(observed - mean) - 1e-12
                  for signs in flips)  # fmt: skip
    return extreme / len(flips)
