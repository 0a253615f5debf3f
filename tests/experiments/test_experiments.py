"""The experiments on the simulator: closed-loop evaluation, the resumable ablation matrix, the demo."""

from __future__ import annotations

import json

import pytest

from helpers import CPU_PROFILE, SPECS, TINY
from soundact.experiments.ablate import TABLE_I, Row, run_matrix, write_table
from soundact.experiments.evaluate import evaluate


@pytest.fixture(scope="module")
def sim_data(tmp_path_factory):
    from soundact.sim.collect import collect

    path = tmp_path_factory.mktemp("sim") / "demos.zarr"
    collect(path, 4, image_size=32, seed=0, progress=False)
    return path


def test_table_i_pairs_every_row_with_its_setting_and_a_spec_file():
    for row in TABLE_I:
        assert (SPECS / f"{row.spec}.yaml").is_file()
    settings = {(r.spec, r.setting) for r in TABLE_I}
    assert ("no_audio_aug", "unseen_distractors") in settings
    assert ("audio_only", "clutter_decoy") in settings and ("ours", "random_init") in settings
    assert all(r.setting == "in_distribution" for r in TABLE_I if r.group.startswith("1 "))


def test_evaluation_is_deterministic_and_counts_episodes(sim_data, tmp_path):
    from helpers import tiny_spec
    from soundact.checkpoint import load_policy
    from soundact.train.trainer import train

    train(tiny_spec("audio_only"), sim_data, tmp_path / "run", max_steps=2, progress=False)
    policy = load_policy(tmp_path / "run")
    a = evaluate(policy, "in_distribution", image_size=32, max_episodes=2, max_episode_steps=12, progress=False,
                 video=tmp_path / "ep.gif")
    b = evaluate(policy, "in_distribution", image_size=32, max_episodes=2, max_episode_steps=12, progress=False)
    assert len(a.episodes) == 2 and all(e.steps <= 12 for e in a.episodes)
    assert a.to_json() == b.to_json()
    assert (tmp_path / "ep.gif").stat().st_size > 0
    with pytest.raises(ValueError, match="unknown evaluation setting 'moon'"):
        evaluate(policy, "moon")
    # a caller's own scenarios replace the setting's fixed list
    from soundact.sim.scenarios import sample_training_scenario

    mine = [sample_training_scenario(seed) for seed in (101, 102, 103)]
    c = evaluate(policy, "in_distribution", image_size=32, max_episode_steps=5, progress=False, scenarios=mine)
    assert [e.seed for e in c.episodes] == [101, 102, 103]


def test_the_matrix_writes_its_table_and_skips_finished_work(sim_data, tmp_path):
    import csv
    import math

    import numpy as np

    rows = [Row("1 test", "Audio-Only", "audio_only", "in_distribution", (0.73, 0.15, 0.17, 0.12)),
            Row("1 test", "Vision-Only", "vision_only", "in_distribution", None)]
    kwargs = dict(specs_dir=SPECS, profile=CPU_PROFILE, overlay=TINY, seeds=(0, 1), rows=rows, max_steps=2,
                  max_episodes=1, max_episode_steps=8, fresh_episodes=2, progress=False)
    table = run_matrix(sim_data, tmp_path, **kwargs)
    assert [r["method"] for r in table] == ["Audio-Only", "Vision-Only"]
    assert table[0]["paper_sr"] == "0.73 ± 0.15" and table[1]["paper_sr"] == ""
    for r in table:
        # 1 fixed + 2 fresh episodes per seed, pooled over the two seeds
        assert r["episodes"] == 6 and r["left_n"] + r["right_n"] == 6 and r["left_k"] + r["right_k"] == r["sr_k"]
        assert 0.0 <= r["sr_lo"] <= r["sr_k"] / 6 <= r["sr_hi"] <= 1.0
        # the spread is the sample std over the two seeds' rates, read back from the files on disk
        per_seed = []
        for seed in (0, 1):
            eps = [e for f in sorted(tmp_path.glob(f"runs/{r['spec']}-seed{seed}/eval-*.json"))
                   for e in json.loads(f.read_text())["episodes"]]
            per_seed.append(np.mean([e["success"] for e in eps]))
        assert r["sr_mean"] == pytest.approx(np.mean(per_seed))
        assert r["sr_std"] == pytest.approx(np.std(per_seed, ddof=1))
    fresh = json.loads((tmp_path / "runs/audio_only-seed1/eval-in_distribution-fresh.json").read_text())
    assert [e["scenario"] for e in fresh["episodes"]] == ["in_distribution-fresh/00-left", "in_distribution-fresh/01-right"]
    paths = write_table(table, tmp_path)
    md = paths["md"].read_text()
    assert "| Audio-Only |" in md and "sample std (ddof = 1" in md and "plus 2 fresh ones per seed" in md and "| 6 | " in md
    assert paths["png"].stat().st_size > 0 and paths["csv"].read_text().startswith("group,method")
    verdict_rows = list(csv.DictReader(paths["verdicts_csv"].open()))
    a2 = next(v for v in verdict_rows if v["claim"] == "(a) 2")
    assert a2["verdict"] in ("holds", "reversed", "within noise") and "audio_only" in a2["left"]
    assert next(v for v in verdict_rows if v["claim"] == "(a) 1")["verdict"] == "not run"  # no ours row here
    assert "| (a) 2 |" in paths["verdicts_md"].read_text()
    # a second run trains and evaluates nothing: everything is on disk
    done = {p: p.stat().st_mtime_ns for p in tmp_path.glob("runs/*/*.json")}
    assert len(done) == 16  # 2 specs x 2 seeds x (run record, done, fixed, fresh)
    assert run_matrix(sim_data, tmp_path, **kwargs) == table
    assert {p: p.stat().st_mtime_ns for p in tmp_path.glob("runs/*/*.json")} == done
    # without fresh episodes the fixed ones alone make the cell; the fresh files stay as they were
    alone = run_matrix(sim_data, tmp_path, **dict(kwargs, fresh_episodes=0, seeds=(0,)))
    assert all(r["episodes"] == 1 and math.isnan(r["sr_std"]) for r in alone)
    assert {p: p.stat().st_mtime_ns for p in tmp_path.glob("runs/*/*.json")} == done
    assert "± –" in write_table(alone, tmp_path / "one")["md"].read_text()


@pytest.mark.slow
def test_demo_quick_runs_the_whole_path(tmp_path):
    from soundact.experiments.demo import run_demo

    result = run_demo(tmp_path / "demo", quick=True, specs_dir=SPECS, progress=False)
    assert result["eval_episodes"] == 2 and 0.0 <= result["sr"] <= 1.0
    saved = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert saved["sr"] == result["sr"]
    assert len(saved["outcomes"]) == 2 and saved["sr"] == sum(o["success"] for o in saved["outcomes"]) / 2
    assert (tmp_path / "demo" / "policy" / "model.safetensors").is_file()
