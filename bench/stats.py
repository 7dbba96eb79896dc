"""Statistics shared by the benchmarks: means with 95% Student-t intervals over seeds (clipped
to what the measured quantity can be), differences of two such means, Wilson intervals of
success counts and of rates per seed, percentile summaries of timings, and the one formatter
of an interval.

Every benchmark summarises with these, so one figure means the same in every report. They are
units-agnostic: values come out in the unit they went in (scale durations first).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt
from scipy import stats

FloatArray = npt.NDArray[np.float64]


def interval(
    runs: npt.ArrayLike, bounds: tuple[float, float] | None = None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Mean and 95% confidence interval (Student t) over the first axis (one row per seed).

    With a single run the interval collapses to the mean. ``bounds`` is the range the quantity
    can take (e.g. a success probability's ``(0, 1)``, or the worst and the optimal score of an
    env): the interval is clipped to it, since with few seeds the t interval of a mean near an
    end of its range would otherwise claim impossible values.
    """
    data = np.asarray(runs, dtype=np.float64)
    mean = data.mean(axis=0)
    n = data.shape[0]
    if n < 2:
        return mean, mean.copy(), mean.copy()
    half = stats.t.ppf(0.975, n - 1) * data.std(axis=0, ddof=1) / math.sqrt(n)
    low, high = mean - half, mean + half
    if bounds is not None:
        low, high = np.clip(low, *bounds), np.clip(high, *bounds)
    return mean, low, high


def difference(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """Mean of ``a`` minus mean of ``b`` and its 95% Welch interval (independent samples).

    The samples may differ in size and spread; each needs at least two values, else
    ``ValueError``. When both samples are constant the interval collapses to the difference.
    """
    x, y = _finite(a), _finite(b)
    if x.size < 2 or y.size < 2:
        raise ValueError("a difference interval needs at least two values on each side")
    delta = float(x.mean() - y.mean())
    vx, vy = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
    if vx + vy == 0.0:
        return delta, delta, delta
    dof = (vx + vy) ** 2 / (vx**2 / (x.size - 1) + vy**2 / (y.size - 1))
    half = float(stats.t.ppf(0.975, dof)) * math.sqrt(vx + vy)
    return delta, delta - half, delta + half


def wilson(successes: int, n: int) -> tuple[float, float]:
    """95% Wilson score interval of a success probability from ``successes`` of ``n`` trials.

    Unlike the normal approximation it stays inside [0, 1] and is not empty at 0 or ``n``
    successes, which matters for counts over ten seeds. Raises ``ValueError`` for ``n < 1`` or
    ``successes`` outside [0, n].
    """
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n and n >= 1, got {successes} of {n}")
    bounds = stats.binomtest(successes, n).proportion_ci(0.95, method="wilson")
    return float(bounds.low), float(bounds.high)


def fmt(stat: Mapping[str, float | None], digits: int = 3) -> str:
    """``mean [low, high]`` of a ``{"mean", "low", "high"}`` summary; ``-`` if it has no mean.

    The interval is left out when it collapses to the mean (one run, or all runs equal) or is
    not finite.
    """
    mean, low, high = stat["mean"], stat.get("low"), stat.get("high")
    if mean is None:
        return "-"
    if low is None or high is None or low == high or not math.isfinite(high - low):
        return f"{mean:.{digits}g}"
    return f"{mean:.{digits}g} [{low:.{digits}g}, {high:.{digits}g}]"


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
