"""The benchmarks' shared statistics (bench.stats): percentiles and timing summaries."""

from __future__ import annotations

import statistics

import numpy as np
import pytest

from bench.stats import percentiles, summary


def test_percentiles_interpolate_between_ranks_in_the_values_unit() -> None:
    values = [3.0, 1.0, 2.0, 10.0]
    result = percentiles(values, (50, 90, 99.9))
    assert list(result) == ["p50", "p90", "p99.9"]
    assert result["p50"] == statistics.median(values)
    assert result["p90"] == pytest.approx(3.0 + 0.7 * 7.0)  # rank 0.9 * 3 = 2.7 of 1, 2, 3, 10
    assert percentiles(np.asarray(values) * 1e3, (50,))["p50"] == pytest.approx(2500.0)
    assert percentiles([4.0], (0, 100)) == {"p0": 4.0, "p100": 4.0}


def test_summary_names_the_unit_in_every_key_but_the_count() -> None:
    rng = np.random.default_rng(0)
    seconds = rng.exponential(0.002, size=500)
    result = summary(seconds * 1e3, unit="ms")
    assert list(result) == ["n", "p50_ms", "p90_ms", "p99_ms", "mean_ms", "max_ms"]
    assert result["n"] == 500
    assert result["p50_ms"] < result["p90_ms"] < result["p99_ms"] <= result["max_ms"]
    assert result["mean_ms"] == pytest.approx(1e3 * seconds.mean())
    assert summary([1.0, 3.0], (50,)) == {"n": 2, "p50": 2.0, "mean": 2.0, "max": 3.0}


@pytest.mark.parametrize(
    ("values", "percents", "message"),
    [
        ([], (50,), "no values"),
        ([1.0, float("nan")], (50,), "finite"),
        ([1.0, float("inf")], (50,), "finite"),
        ([1.0, 2.0], (101,), "outside"),
        ([1.0, 2.0], (-1,), "outside"),
    ],
)
def test_bad_input_is_refused(values: list[float], percents: tuple[float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        percentiles(values, percents)
    with pytest.raises(ValueError, match=message):
        summary(values, percents)
