"""The benchmarks' shared statistics (bench.stats): intervals over seeds, differences, seed
counts, the formatter, percentiles and timing summaries."""

from __future__ import annotations

import math
import statistics

import numpy as np
import pytest

from bench.stats import difference, fmt, interval, percentiles, summary, wilson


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


def test_interval_is_clipped_to_the_range_the_quantity_can_take() -> None:
    scores = [0.70, 0.74, 0.74]  # near FrozenLake's optimum 0.7442
    mean, low, high = interval(scores)
    assert high > 0.7442  # the plain t interval claims impossible scores
    clipped_mean, clipped_low, clipped_high = interval(scores, (0.0, 0.7442))
    assert clipped_mean == mean and clipped_low == low and clipped_high == 0.7442
    _, low_rate, _ = interval([0.0, 0.0, 0.1], (0.0, 1.0))
    assert low_rate == 0.0
    single = interval([0.3], (0.0, 1.0))
    assert single == (0.3, 0.3, 0.3)


def test_difference_is_welch_interval_of_the_means() -> None:
    # One side constant: Welch's degrees of freedom are the other side's n - 1 = 1, so the
    # half width is t(0.975, 1) * sd / sqrt(n) = 12.706 * sqrt(2) / sqrt(2).
    delta, low, high = difference([1.0, 3.0], [0.0, 0.0, 0.0])
    assert delta == 2.0
    assert (low, high) == pytest.approx((2.0 - 12.7062, 2.0 + 12.7062), abs=1e-3)
    swapped = difference([0.0, 0.0, 0.0], [1.0, 3.0])
    assert swapped == pytest.approx((-2.0, -high, -low))
    assert difference([1.0, 1.0], [0.5, 0.5]) == (0.5, 0.5, 0.5)
    with pytest.raises(ValueError, match="at least two"):
        difference([1.0], [0.0, 1.0])


def test_wilson_interval_of_seed_counts() -> None:
    z2 = 1.959964**2
    assert wilson(0, 10) == pytest.approx((0.0, z2 / (10 + z2)))  # not empty at 0 of n
    assert wilson(10, 10) == pytest.approx((10 / (10 + z2), 1.0))
    assert wilson(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    for bad in ((11, 10), (-1, 10), (0, 0)):
        with pytest.raises(ValueError, match="successes"):
            wilson(*bad)


def test_fmt_writes_mean_and_interval_once_for_every_report() -> None:
    assert fmt({"mean": 0.5, "low": 0.4, "high": 0.6}) == "0.5 [0.4, 0.6]"
    assert fmt({"mean": 1234.5, "low": 1000.0, "high": 1500.0}, 2) == "1.2e+03 [1e+03, 1.5e+03]"
    assert fmt({"mean": 0.5, "low": 0.5, "high": 0.5}) == "0.5"
    assert fmt({"mean": 0.5, "low": None, "high": None}) == "0.5"
    assert fmt({"mean": 2.0, "low": -math.inf, "high": math.inf}) == "2"
    assert fmt({"mean": None, "low": None, "high": None}) == "-"
