"""``sspql bench fault-nodes --quick``: every fault reaches its node, nothing crashes.

The quick version of the fault figures (the full one is ``sspql bench fault-nodes``): the
simulated base and controller as processes, paused, killed and fed malformed samples; the
three drivers as processes with their devices unplugged and replugged under new nodes; random
CAN frames and MAVLink bytes into in-process driver nodes. Every process is ended by the
bench itself (its set-ups stop them on the way out, pass or fail).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench.fault_nodes import QUICK, run_node_faults, table

pytestmark = pytest.mark.slow


@pytest.mark.timeout(480)
def test_quick_fault_run_reports_every_part_and_no_crash(tmp_path: Path) -> None:
    results = run_node_faults(tmp_path, quick=True)
    assert json.loads((tmp_path / "fault_nodes.json").read_text()) == results
    assert results["crashes"] == 0

    paused = {entry["node"]: entry for entry in results["pause"]}
    assert set(paused) == {"controller", "sim-base"}
    controller, base = paused["controller"], paused["sim-base"]
    # the controller stopped: the base's deadman (0.5 s) stops the robot before SIGCONT
    assert controller["still_after_s"] is not None
    assert controller["still_after_s"] < controller["stopped_s"]
    # the base stopped: the controller pauses on stale odometry (0.5 s), well before SIGCONT
    assert base["controller_paused_after_s"] < base["stopped_s"]
    assert "no fresh" in base["pause_reason"]
    for entry in (controller, base):
        assert entry["commanding_after_s"] is not None and entry["died"] == []
        assert entry["learning_after_s"] is not None or entry["learning_after_rearm_s"]
    (killed,) = results["kill"]
    assert killed["node"] == "sim-base" and killed["controller_paused_after_s"] is not None
    assert killed["commanding_after_s"] is not None

    assert [entry["device"] for entry in results["unplug"]] == ["can-base", "sonar", "camera"]
    for entry in results["unplug"]:
        assert entry["recovered"] == entry["replugs"] == QUICK.unplugs, entry
        assert entry["nodes"][0] != entry["nodes"][1]  # back under another node
        assert entry["replug_to_data_s"]["max_s"] < 30.0

    per_key = results["garbage"]["per_key"]
    assert len(per_key) == 9  # base 3, real-time controller 5, lockstep controller 1
    for key, entry in per_key.items():
        assert entry["sent"] == QUICK.garbage_per_key, key
        assert entry["dropped"] >= entry["sent"], key
    assert results["garbage"]["learning_steps_meanwhile"] > 0

    frames, mavlink = results["can_frames"], results["mavlink_bytes"]
    assert frames["frames"] == QUICK.can_frames and frames["crashes"] == 0
    counters = frames["driver_counters"]
    assert counters["unknown_frames"] + counters["malformed_frames"] > QUICK.can_frames / 2
    assert counters["error_frames"] == frames["kinds"]["error"]
    assert mavlink["bytes"] >= QUICK.mavlink_bytes and mavlink["crashes"] == 0
    assert mavlink["scans_after"]
    assert mavlink["driver_counters"]["bad_data"] + mavlink["driver_counters"]["crc_errors"] > 0

    text = table(results)
    for title in ("SIGSTOP", "SIGKILL", "unplugged", "malformed samples", "can_frames",
                  "mavlink_bytes", "crashes in all: 0"):  # fmt: skip
        assert title in text
