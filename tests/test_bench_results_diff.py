"""``sspql bench results-diff``: two bench paper results agree to the bit, timings aside."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from bench import results_diff

RESULTS = {
    "turn": {"sspql": [[3, 1, 2]], "optimal": 2.25, "steps_per_cpu_second": 900.0,
             "ci95": [math.nan, 1.5]},
    "config": {"seeds": 1, "learning_seconds": 12.5, "total_seconds": 40.1},
}


def write(folder: Path, results: dict) -> Path:
    folder.mkdir()
    (folder / "results.json").write_text(json.dumps(results))
    return folder


def test_timings_aside_the_same_results_agree(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    other = json.loads(json.dumps(RESULTS))
    other["turn"]["steps_per_cpu_second"] = 2500.0
    other["config"]["total_seconds"] = 15.0
    a, b = write(tmp_path / "a", RESULTS), write(tmp_path / "b", other)
    assert results_diff.main([str(a), str(b / "results.json")]) == 0
    assert "same results" in capsys.readouterr().out


def test_a_step_or_the_last_bit_of_a_float_differs(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    other = json.loads(json.dumps(RESULTS))
    other["turn"]["sspql"][0][2] = 3
    other["turn"]["optimal"] = math.nextafter(2.25, 3.0)
    a, b = write(tmp_path / "a", RESULTS), write(tmp_path / "b", other)
    assert results_diff.main([str(a), str(b)]) == 1
    out = capsys.readouterr().out
    assert "$.turn.sspql[0][2]: 2 against 3" in out
    assert "$.turn.optimal: 2.25 against 2.2500000000000004" in out


def test_a_missing_file_is_refused_in_one_line(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    a = write(tmp_path / "a", RESULTS)
    assert results_diff.main([str(a), str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sspql bench results-diff: error: ") and err.count("\n") == 1
