"""Medians and spread over repeats, and percentiles of samples."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Spread:
    """A figure over repeats: median, least and greatest value, how many repeats."""

    median: float
    lo: float
    hi: float
    n: int

    def text(self) -> str:
        if self.n <= 1:
            return number(self.median)
        return f"{number(self.median)} [{number(self.lo)}, {number(self.hi)}]"


def number(v: float) -> str:
    """Three significant digits, thousands separated (12,300 rather than 1.23e+04)."""
    if not math.isfinite(v) or abs(v) < 1000:
        return f"{v:.3g}"
    return f"{float(f'{v:.3g}'):,.0f}"


def spread(values: Sequence[float]) -> Spread:
    """Median, min and max of `values` (NaN for none)."""
    a = np.asarray(values, dtype=np.float64)
    a = a[~np.isnan(a)]
    if a.size == 0:
        nan = float("nan")
        return Spread(nan, nan, nan, 0)
    return Spread(float(np.median(a)), float(a.min()), float(a.max()), int(a.size))


def percentile(samples: Sequence[float], q: float) -> float:
    """The q-th percentile (0-100) of `samples`, NaN when there are none."""
    if len(samples) == 0:
        return float("nan")
    return float(np.percentile(np.asarray(samples, dtype=np.float64), q))
