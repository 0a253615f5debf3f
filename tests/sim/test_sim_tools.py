"""The bench and figure commands: they produce their files, and the level sweep shows the cue it is meant to show."""

from __future__ import annotations

import numpy as np

from soundact.cli import main
from soundact.sim import bench
from soundact.sim.figures import level_sweep


def test_bench_writes_a_table_against_real_time(tmp_path):
    configs = [("image 32 px, no audio", dict(image_size=32, compute_audio=False), "in_distribution")]
    rows = bench.run(steps=20, resets=1, repeats=1, configs=configs, log=lambda *_: None)
    bench.write_report(rows, 20, tmp_path / "speed.md", tmp_path / "speed.png")
    text = (tmp_path / "speed.md").read_text()
    assert "| image 32 px, no audio |" in text and "x real time (20/s)" in text
    assert rows[0]["steps_per_s"] > 0 and (tmp_path / "speed.png").stat().st_size > 1000


def test_level_sweep_changes_side_as_the_arm_passes_the_clock():
    r = level_sweep(clock_xy=(0.52, 0.40), y_range=(-0.10, 0.75), speed=0.02, ambient_level=0.0)
    before, after = r["y"] < 0.25, r["y"] > 0.60
    assert np.median(r["band_ild_db"][before]) > 3.0  # clock to the left: left louder
    assert np.median(r["band_ild_db"][after]) < -3.0  # past it: right louder


def test_cli_bench_rejects_too_few_steps(capsys):
    assert main(["sim", "bench", "--steps", "5"]) == 2
    assert "--steps must be at least 20" in capsys.readouterr().err
