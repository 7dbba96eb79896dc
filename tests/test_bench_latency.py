"""``sspql bench latency`` end to end on a few ticks: the file the issue asks for, with the
round trip, the codec relay, the loop and the plumbing floor measured in the same run (the
figures themselves are the benchmark's business, not a test's)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench.latency import WARMUP, run_latency

pytestmark = pytest.mark.slow


def test_latency_bench_writes_each_figure_of_every_block(tmp_path: Path) -> None:
    report = run_latency(tmp_path, rounds=100, ticks=2 * (WARMUP + 100), blocks=2, seed=3,
                         realtime_s=1.5)
    written = json.loads((tmp_path / "latency.json").read_text())
    assert written == json.loads(json.dumps(report))
    for figure in ("zenoh_rtt_us", "codec_relay_us", "loop_latency_us", "plumbing_floor_us"):
        assert 0 < written[figure]["p50"] <= written[figure]["p99"], figure
    assert written["ticks_per_s"] > 0
    assert written["rtt_rounds"] == 100
    assert written["loop_ticks"] >= 2 * 90  # ticks resent while a route formed are left out
    assert len(written["blocks"]) == 2
    ratio = written["loop_latency_us"]["p99"] / written["zenoh_rtt_us"]["p99"]
    assert written["loop_p99_over_rtt_p99"] == pytest.approx(ratio)
    assert written["target_met"] == (ratio <= 2.0)
    relay_ratio = written["codec_relay_us"]["p99"] / written["zenoh_rtt_us"]["p99"]
    assert written["relay_p99_over_rtt_p99"] == pytest.approx(relay_ratio)
    # the real-time controller (journal, recording, drivers' rate) and its floor, every block
    realtime = written["realtime"]
    loop, floor = realtime["sample_to_command_us"], realtime["plumbing_floor_us"]
    assert set(loop) == {"p50", "p99", "max"} and set(floor) >= {"p50", "p99"}
    assert 0 < loop["p50"] <= loop["p99"] <= loop["max"]
    assert 0 < floor["p50"] <= floor["p99"]
    assert realtime["p99_over_floor_p99"] == pytest.approx(loop["p99"] / floor["p99"])
    assert realtime["samples"] > 0
    assert 0 < realtime["max_command_gap_ms"] < realtime["deadman_ms"]  # never halted
    assert all(block["realtime_sample_to_command_us"] for block in written["blocks"])
    assert (tmp_path / "block-0" / "realtime" / "recording.controller.rrd").exists()
    assert (tmp_path / "block-0" / "realtime" / "state").is_dir()  # journaled on disk


def test_latency_bench_refuses_real_time_runs_too_short_to_time() -> None:
    with pytest.raises(ValueError, match="real-time runs"):
        run_latency(Path("unused"), rounds=100, ticks=2 * WARMUP, blocks=1, seed=0,
                    realtime_s=0.5)


def test_latency_bench_refuses_blocks_too_short_to_time() -> None:
    with pytest.raises(ValueError, match="ticks per block"):
        run_latency(Path("unused"), rounds=100, ticks=WARMUP, blocks=1, seed=0)
