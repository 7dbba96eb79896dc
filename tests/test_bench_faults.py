"""``sspql bench faults --quick``: a few controller kills and every kind of damaged state,
with the numbers that must be 0 at 0 (issue 13)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench.faults import SECTIONS, main
from bench.faults_damage import DAMAGES

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


def test_bench_faults_quick_loses_and_doubles_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--out", str(tmp_path), "--quick", "--seed", "5"]) == 0
    results = json.loads((tmp_path / "faults.json").read_text())
    assert {s.name for s in SECTIONS} <= results.keys()

    kills = results["kills"]
    assert kills["kills"] == 3 and len(kills["runs"]) == 4
    assert kills["transitions_journaled"] > 0
    for figure in ("lost", "doubled", "restore_mismatches", "numbering_faults",
                   "journals_needing_repair"):
        assert kills[figure] == 0, (figure, kills["runs"])
    assert kills["transitions_acted_on_seen"] <= kills["transitions_journaled"]

    cases = results["damage"]["cases"]
    assert set(cases) == set(DAMAGES)
    for name, case in cases.items():
        assert case["detected"] and case["learning_goes_on"], (name, case)
        assert case["steps_restored"] + case["steps_lost"] == case["steps_before"], name
        assert case["rows_lost_reported"] <= case["rows_before"] - case["restored_from_row"]
        journal_damaged = "journal" in name
        assert case["set_aside"] == (journal_damaged and name != "journal missing"), name
        if not journal_damaged:  # a snapshot's damage costs nothing: the journal has it all
            assert case["steps_lost"] == 0 and case["rows_kept"] == case["rows_before"], name

    shown = capsys.readouterr().out
    assert "lost 0, doubled 0, restore mismatches 0" in shown
    assert "journal truncated" in shown and "both snapshots bad" in shown
    assert not list(tmp_path.glob("faults-*"))  # scratch directories are cleaned up


def test_bench_faults_refuses_an_unknown_section(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["--out", str(tmp_path), "--only", "kills,nosuch"])
    assert exit_.value.code == 2
    assert "unknown section(s) nosuch; choose from kills, damage" in capsys.readouterr().err
