"""The counted fault round (bench/fault_round.py) at a few cases per area: its harness classifies as it says, and
what it once found stays fixed (the full round, several hundred cases, is run by hand: docs/results/fault-round.md)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench"


@pytest.fixture(scope="module")
def round_module():
    sys.path.insert(0, str(BENCH))
    try:
        import fault_round
        from faults import harness

        yield fault_round, harness
    finally:
        sys.path.remove(str(BENCH))


def test_the_harness_tells_each_outcome_apart(round_module, tmp_path):
    _, h = round_module
    from soundact.errors import DatasetError

    mine = tmp_path / "mine.txt"
    mine.write_text("x")

    def lose():
        mine.write_text("y")
        raise DatasetError("refused, but too late")

    def crash():
        raise KeyError("a bug")

    cases = [h.Case("t", "clear", lambda: (_ for _ in ()).throw(DatasetError("ds.zarr: bad")), ("ds.zarr",)),
             h.Case("t", "misleading", lambda: (_ for _ in ()).throw(DatasetError("bad")), ("ds.zarr",)),
             h.Case("t", "silent", lambda: 3),
             h.Case("t", "traceback", crash),
             h.Case("t", "lost", lose, watch=(mine,)),
             h.Case("t", "handled", lambda: 3, expect="accept", check=lambda r: None),
             h.Case("t", "wrong result", lambda: 3, expect="accept", check=lambda r: (_ for _ in ()).throw(
                 AssertionError("not 4"))),
             h.Case("t", "cli refusal", lambda: h.CliResult(2, "", "soundact x: error: ds.zarr: bad\n"), ("ds.zarr",)),
             h.Case("t", "cli traceback", lambda: h.CliResult(1, "", "Traceback (most recent call last):\n"))]
    got = [h.run_case(c).outcome for c in cases]
    assert got == ["clear", "misleading", "silent", "traceback", "lost", "handled", "silent", "clear", "traceback"]
    added = tmp_path / "folder"
    added.mkdir()
    (added / "theirs").write_text("a")
    grow = h.Case("t", "a file added beside", lambda: (added / "new").write_text("b"), expect="accept", watch=(added,))
    assert h.run_case(grow).outcome == "handled"  # adding beside the user's files loses nothing


@pytest.mark.parametrize("area", ["datasets", "runs", "lerobot", "robot", "checkpoints", "api"])
def test_a_small_round_of_each_area_finds_nothing_lost_silent_or_a_traceback(round_module, area, capsys):
    fault_round, _ = round_module
    code = fault_round.main(["--areas", area, "--per-area", "6", "--seed", "11"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert f"| {area} |" in out
