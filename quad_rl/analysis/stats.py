"""Statistics shared by the studies and the robustness benchmark: the Student-t interval of
a mean, the Wilson interval of a proportion, and Holm's correction of several p-values."""

from __future__ import annotations

import numpy as np


def mean_ci(values) -> tuple[float, float, int]:
    """Mean and the half-width of its 95 % Student-t confidence interval over the finite
    values (NaN half-width for fewer than two)."""
    from scipy import stats
    values = np.asarray([v for v in values if np.isfinite(v)], dtype=float)
    n = len(values)
    if n == 0:
        return float('nan'), float('nan'), 0
    if n == 1:
        return float(values[0]), float('nan'), 1
    half = stats.t.ppf(0.975, n - 1) * values.std(ddof=1) / np.sqrt(n)
    return float(values.mean()), float(half), n


# The two-sided 95 % normal quantile.
Z95 = 1.959963984540054


def wilson(successes: int, n: int) -> tuple[float, float]:
    """The 95 % Wilson score interval of a proportion successes/n ((nan, nan) for n = 0):
    inside [0, 1] and not collapsed at 0 or n, unlike the normal interval."""
    if n == 0:
        return float('nan'), float('nan')
    p, z2 = successes / n, Z95 ** 2
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = Z95 * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return float(centre - half), float(centre + half)


def holm(pvalues) -> list[float]:
    """Holm's step-down adjusted p-values, in the order given: the i-th smallest times
    (m - i), made non-decreasing along that order, capped at 1; NaN stays NaN and does not
    count in m."""
    p = np.asarray(pvalues, dtype=float)
    finite = np.flatnonzero(np.isfinite(p))
    adjusted = np.full(len(p), np.nan)
    running = 0.0
    for rank, i in enumerate(finite[np.argsort(p[finite], kind='stable')]):
        running = max(running, min(1.0, (len(finite) - rank) * p[i]))
        adjusted[i] = running
    return adjusted.tolist()
