"""Statistics shared by the benchmarks: means with 95% Student-t intervals over seeds, rates
with 95% Wilson intervals, and percentile summaries of timings.

Every benchmark summarises with these, so one figure means the same in every report. They are
units-agnostic: values come out in the unit they went in (scale durations first).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from scipy import stats

FloatArray = npt.NDArray[np.float64]


def interval(runs: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Mean and 95% confidence interval (Student t) over the first axis (one row per seed).

    With a single run the interval collapses to the mean.
    """
    data = np.asarray(runs, dtype=np.float64)
    mean = data.mean(axis=0)
    n = data.shape[0]
    if n < 2:
        return mean, mean.copy(), mean.copy()
    half = stats.t.ppf(0.975, n - 1) * data.std(axis=0, ddof=1) / math.sqrt(n)
    return mean, mean - half, mean + half


def rate_interval(runs: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Mean and 95% Wilson score interval over the first axis of rates in [0, 1] (one row
    per seed: successes as booleans, or each seed's rate over a window).

    The Wilson interval stays inside [0, 1] and keeps a width at 0% and 100% with few seeds,
    where a Student-t interval collapses or spills out of the range. Each seed counts once
    (a seed's episodes are not independent of each other), so it is conservative for rates
    pooled over a window.
    """
    data = np.asarray(runs, dtype=np.float64)
    if data.size and (data.min() < 0.0 or data.max() > 1.0):
        raise ValueError("rates must lie in [0, 1]")
    n = data.shape[0]
    mean = data.mean(axis=0)
    z = stats.norm.ppf(0.975)
    centre = (mean + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(mean * (1 - mean) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return mean, np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)


PERCENTS = (50.0, 90.0, 99.0)
"""The percentiles a timing summary reports by default."""


def percentiles(values: npt.ArrayLike, percents: Sequence[float] = PERCENTS) -> dict[str, float]:
    """The ``percents`` (0 to 100) percentiles of ``values``, keyed ``"p50"``, ``"p99.9"``...

    In the unit of ``values``; linear interpolation between the closest ranks (numpy's
    default, so ``p50`` is the median). Raises ``ValueError`` for no values, a value that is
    not finite or a percent outside [0, 100].
    """
    data = _finite(values)
    for percent in percents:
        if not 0.0 <= percent <= 100.0:
            raise ValueError(f"percent {percent} is outside [0, 100]")
    points = np.percentile(data, list(percents))
    return {f"p{percent:g}": float(point) for percent, point in zip(percents, points, strict=True)}


def summary(
    values: npt.ArrayLike, percents: Sequence[float] = PERCENTS, *, unit: str = ""
) -> dict[str, float]:
    """Count ``n``, the ``percents`` percentiles, mean and maximum of ``values``, in their unit.

    A non-empty ``unit`` names it in every key but ``n``: ``summary(seconds * 1e3, unit="ms")``
    gives ``n``, ``p50_ms``, ``p90_ms``, ``p99_ms``, ``mean_ms`` and ``max_ms``. Raises
    ``ValueError`` as :func:`percentiles` does.
    """
    data = _finite(values)
    suffix = f"_{unit}" if unit else ""
    figures = {**percentiles(data, percents), "mean": float(data.mean()), "max": float(data.max())}
    return {"n": data.size, **{f"{key}{suffix}": value for key, value in figures.items()}}


def _finite(values: npt.ArrayLike) -> FloatArray:
    """``values`` as a flat float array; ``ValueError`` if it is empty or holds a NaN or inf."""
    data = np.asarray(values, dtype=np.float64).ravel()
    if data.size == 0:
        raise ValueError("no values to summarise")
    if not np.isfinite(data).all():
        raise ValueError(f"values to summarise must be finite, got {data[~np.isfinite(data)][:3]}")
    return data
