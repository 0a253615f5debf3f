"""The statistics of Table I: the paper's spread over seeds and an interval over pooled episodes."""

from __future__ import annotations

import math
from collections.abc import Sequence


def sample_std(values: Sequence[float]) -> float:
    """Standard deviation with ``ddof=1`` (the paper's: PSR 0.70 ± 0.20 is {0.5, 0.7, 0.9}); NaN for one value."""
    xs = [float(v) for v in values]
    if not xs:
        raise ValueError("sample_std of no values")
    if len(xs) == 1:
        return float("nan")  # one seed has no spread, and 0.00 would read as "no variation"
    mean = sum(xs) / len(xs)
    return math.sqrt(sum((x - mean) ** 2 for x in xs) / (len(xs) - 1))


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of ``k`` successes in ``n`` trials (95 % for z = 1.96)."""
    if n < 0 or k < 0 or k > n:
        raise ValueError(f"wilson: need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    denom = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, mid - half), min(1.0, mid + half)
