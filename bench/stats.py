"""Statistics shared by the benchmarks: means with 95% Student-t intervals over seeds."""

from __future__ import annotations

import math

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
