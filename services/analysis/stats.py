"""Summary statistics of control times and the paired Wilcoxon signed-rank test."""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import scipy.stats

# The smallest n at which an exact two-sided signed-rank test can reach p < 0.05
# (n = 5 gives at least 2/32 = 0.0625): below it a p-value cannot say anything.
MIN_PAIRS = 6


@dataclass(frozen=True)
class PairedTest:
    """Wilcoxon signed-rank test of control time, condition `a` against `b`, paired by operator.

    statistic and p are None with note "n too small" when fewer than MIN_PAIRS operators
    finished both; median_diff is the median of b - a (s).
    """

    a: str
    b: str
    n: int
    operators: tuple[str, ...]
    median_diff: float | None
    statistic: float | None
    p: float | None
    note: str = ""


def mean_sd(values: Sequence[float]) -> tuple[float | None, float | None]:
    """Mean and sample standard deviation (ddof 1); None where undefined."""
    n = len(values)
    if n == 0:
        return None, None
    mean = math.fsum(values) / n
    if n == 1:
        return mean, None
    return mean, math.sqrt(math.fsum((v - mean) ** 2 for v in values) / (n - 1))


def paired_wilcoxon(
    a: str, b: str, times_a: Mapping[str, float], times_b: Mapping[str, float]
) -> PairedTest:
    """Compare the operators present in both mappings (operator -> control time, s)."""
    ops = tuple(op for op in times_a if op in times_b)
    x = [times_a[op] for op in ops]
    y = [times_b[op] for op in ops]
    diffs = sorted(yi - xi for xi, yi in zip(x, y, strict=True))
    median = None
    if diffs:
        mid = len(diffs) // 2
        median = diffs[mid] if len(diffs) % 2 else (diffs[mid - 1] + diffs[mid]) / 2.0
    if len(ops) < MIN_PAIRS:
        return PairedTest(a, b, len(ops), ops, median, None, None, "n too small")
    with warnings.catch_warnings():
        # All-zero differences make scipy divide 0 by 0 on its way to p = 1.
        warnings.simplefilter("ignore", RuntimeWarning)
        res = scipy.stats.wilcoxon(x, y)
    return PairedTest(a, b, len(ops), ops, median, float(res.statistic), float(res.pvalue))
