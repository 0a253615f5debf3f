"""Table II (the audio memories): its rows, the fresh episodes of the memory settings, and a toy matrix through the
same machinery as Table I."""

from __future__ import annotations

import csv
import json

import pytest

from helpers import CPU_PROFILE, SPECS, TINY
from soundact.experiments.ablate import Row, fresh_scenarios, run_folder_name, run_matrix, write_table
from soundact.experiments.table2 import CLAIMS_TITLE, LATCH, MEMORY_CLAIMS, OURS, TABLE_II, TABLE_II_SETTINGS, TITLE
from soundact.settings import MEMORY_SETTINGS


def test_table_ii_has_every_method_in_every_setting_and_its_claims_name_its_cells():
    for row in TABLE_II:
        assert (SPECS / f"{row.spec}.yaml").is_file(), row.spec
    cells = {(r.spec, r.setting) for r in TABLE_II}
    specs = {r.spec for r in TABLE_II}
    assert len(cells) == len(TABLE_II) == len(specs) * len(TABLE_II_SETTINGS)
    assert set(MEMORY_SETTINGS) <= set(TABLE_II_SETTINGS) and "in_distribution" in TABLE_II_SETTINGS
    for claim in MEMORY_CLAIMS:
        assert (claim.left, claim.setting) in cells
        assert isinstance(claim.right, float) or (claim.right, claim.setting) in cells
    assert run_folder_name(LATCH, 2) == "memory-ours+bearing_latch-seed2"


def test_fresh_memory_episodes_are_drawn_from_their_setting_with_unused_seeds():
    first = fresh_scenarios(4, 0, setting="single_beep")
    assert [s.name for s in first] == [f"single_beep-fresh/{i:02d}-{side}" for i, side in
                                       enumerate(("left", "right", "left", "right"))]
    assert all(s.setting == "single_beep" and s.clock_side == side for s, side in
               zip(first, ("left", "right", "left", "right")))
    taken = {first[0].seed}
    assert first[0].seed not in {s.seed for s in fresh_scenarios(4, 0, exclude=taken, setting="single_beep")}


@pytest.fixture(scope="module")
def memory_data(tmp_path_factory):
    from soundact.sim.collect import collect

    path = tmp_path_factory.mktemp("mem") / "demos.zarr"
    collect(path, 2, image_size=32, seed=0, progress=False, memory_mix=1.0)
    return path


def test_a_toy_table_ii_runs_the_memory_settings_with_fresh_episodes_and_checks_its_claims(memory_data, tmp_path):
    rows = [Row("sound_stops_1s", "no memory", OURS, "sound_stops_1s", None),
            Row("sound_stops_1s", "bearing_latch", LATCH, "sound_stops_1s", None)]
    table = run_matrix(memory_data, tmp_path, specs_dir=SPECS, profile=CPU_PROFILE, overlay=TINY, seeds=(0,),
                       rows=rows, max_steps=2, max_episodes=1, max_episode_steps=4, fresh_episodes=2, progress=False)
    assert [r["episodes"] for r in table] == [3, 3]  # one fixed and two fresh
    fresh = json.loads((tmp_path / "runs/memory-ours+bearing_latch-seed0/eval-sound_stops_1s-fresh.json").read_text())
    names = [e["scenario"] for e in fresh["episodes"]]
    assert names == ["sound_stops_1s-fresh/00-left", "sound_stops_1s-fresh/01-right"]
    assert all(e["hold_steps"] > 0 for e in fresh["episodes"])  # memory episodes: the arm held while it rings
    paths = write_table(table, tmp_path, title=TITLE, claims=MEMORY_CLAIMS, claims_title=CLAIMS_TITLE)
    md = paths["md"].read_text()
    assert md.startswith(f"# {TITLE}")
    assert [(r["fresh_k"] <= 2, r["fresh_n"]) for r in table] == [(True, 2), (True, 2)]  # the fresh ones alone
    assert f"| {table[1]['fresh_k']}/2 | " in md.split("| bearing_latch |")[1].splitlines()[0]
    verdicts = {v["claim"]: v for v in csv.DictReader(paths["verdicts_csv"].open())}
    stops_1s = next(c.key for c in MEMORY_CLAIMS if c.right == OURS and c.setting == "sound_stops_1s" and c.left == LATCH)
    assert verdicts[stops_1s]["verdict"] in ("holds", "reversed", "within noise")
    assert verdicts["(m) 2"]["verdict"] == "not run"  # no single_beep rows here
    assert paths["verdicts_md"].read_text().startswith(f"# {CLAIMS_TITLE}")


def test_ablate_refuses_a_spec_its_table_does_not_have(tmp_path, capsys):
    from soundact.cli import main

    assert main(["ablate", "--table", "II", "--data", str(tmp_path), "--only", "vision_only"]) != 0
    assert "--only: Table II has no spec vision_only; its specs: memory/ours+bearing_latch" in capsys.readouterr().err
