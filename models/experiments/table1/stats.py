"""The statistics of the Table I report: mean and sample standard deviation over seeds, and the
trailing moving average of the training curves. Pure functions of lists of floats (standard
library only)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

__all__ = ["moving_average", "stat"]


def stat(values: Sequence[float | None]) -> dict[str, Any]:
    """``{"mean", "std", "n"}`` of the finite values (None and nan skipped): the mean (None for
    none), the sample std (``ddof = 1``; None for fewer than two) and their count."""
    finite = [float(v) for v in values if v is not None and math.isfinite(v)]
    n = len(finite)
    mean = sum(finite) / n if n else None
    std = None
    if n > 1:
        std = math.sqrt(sum((v - mean) ** 2 for v in finite) / (n - 1))
    return {"mean": mean, "std": std, "n": n}


def moving_average(values: Sequence[float], window: int) -> list[float]:
    """Trailing moving average: entry k is the mean of the last ``min(k + 1, window)``."""
    out, total = [], 0.0
    for k, value in enumerate(values):
        total += value
        if k >= window:
            total -= values[k - window]
        out.append(total / min(k + 1, window))
    return out
