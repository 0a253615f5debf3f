"""A dataset whose chunks are all there but whose contents break the format's rules is refused before training,
with the array, the episode and the index: the corruptions a user's disk, script or edit makes (soundact.data.checks).
"""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest

from helpers import synthetic_store
from soundact.cli import main
from soundact.data.store import DatasetError, EpisodeStore
from soundact.data.windows import ObservationWindows
from soundact.specs import ActionSpec, ObservationSpec

SPEC = (ObservationSpec(image_size=32, audio_seconds=0.5, audio_rate=16000), ActionSpec())
STEPS, PER_STEP = 12, 2400  # 3 episodes of 12 steps at 48 kHz / 20 Hz


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    path = tmp_path_factory.mktemp("clean") / "ds.zarr"
    synthetic_store(path, episodes=3, steps=STEPS, image=32, audio_rate=48000)
    return path


@pytest.fixture
def copy(clean, tmp_path):
    path = tmp_path / "ds.zarr"
    shutil.copytree(clean, path)
    return path


def _group(path):
    import zarr

    return zarr.open_group(str(path), mode="r+")


def _set(path, name, index, value):
    g = _group(path)
    arr = g[name]
    arr[index] = value


def _attrs(path, edit):
    cfg = path / "zarr.json"
    doc = json.loads(cfg.read_text())
    edit(doc["attributes"])
    cfg.write_text(json.dumps(doc))


def _flip_byte_order(path, name):
    cfg = path / name / "zarr.json"
    doc = json.loads(cfg.read_text())
    for codec in doc["codecs"]:
        if codec["name"] == "bytes":
            codec["configuration"]["endian"] = "big"
    cfg.write_text(json.dumps(doc))


def _audio_index_before(p):
    _set(p, "data/audio_index", STEPS + 3, STEPS * PER_STEP - 100)  # episode 1, step 3: inside episode 0's audio


def _audio_index_past(p):
    _set(p, "data/audio_index", STEPS + 3, 2 * STEPS * PER_STEP + 100)


def _audio_index_decreasing(p):
    _set(p, "data/audio_index", STEPS + 5, STEPS * PER_STEP + PER_STEP)


def _shifted_boundaries(p):
    _set(p, "meta/episode_ends", 0, STEPS + 1)  # episode 0 takes episode 1's first step


def _rate_changed(p):
    _attrs(p, lambda a: a["meta"].update(audio_rate=16000))  # 48 kHz samples read as 16 kHz


def _control_rate_changed(p):
    _attrs(p, lambda a: a["meta"].update(control_rate=60.0))


def _lost_chunk_and_attribute(p):
    _attrs(p, lambda a: a.pop("every_chunk_written"))
    (p / "data/state/c/0/0").unlink()


def _audio_scaled(p):
    g = _group(p)
    g["data/audio"][:, : 3 * STEPS * PER_STEP] = g["data/audio"][:, : 3 * STEPS * PER_STEP] * np.float32(1e30)


CASES = {
    "audio_index before its episode": (_audio_index_before, r"episode 1 .*audio_index at step 3 is \d+, outside "),
    "audio_index past its episode": (_audio_index_past, r"episode 1 .*audio_index at step 3 .*outside the episode"),
    "audio_index decreasing": (_audio_index_decreasing, r"episode 1 .*audio_index decreases from 40800 at step 4 to 31200"),
    "shifted episode boundaries": (_shifted_boundaries, r"episode 0 .*timestamp goes from 0\.55 s at step 11 to 0 s"),
    "audio_rate changed": (_rate_changed, r"audio_index advances by 2400 samples a step .*expected about .* = 800"),
    "control_rate changed": (_control_rate_changed, r"timestamp advances by 0\.05 s a step .*= 0\.01667"),
    "byte order flipped": (lambda p: _flip_byte_order(p, "data/state"), r"data/state\[\d+, \d+\] .*expected finite"),
    "chunk and attribute removed": (_lost_chunk_and_attribute, r"episode 0 .*data/state is exactly 0 throughout"),
    "one huge state": (lambda p: _set(p, "data/state", (20, 2), 3e38),
                       r"data/state\[20, 2\] \(episode 1, step 8\) is 3e\+38.*within \+-1e\+06"),
    "one absurd action": (lambda p: _set(p, "data/action", (30, 0), 1e30), r"data/action\[30, 0\] \(episode 2, step 6\)"),
    "nan state": (lambda p: _set(p, "data/state", (4, 0), np.nan), r"data/state\[4, 0\] \(episode 0, step 4\) is nan"),
    "inf timestamp": (lambda p: _set(p, "data/timestamp", 14, np.inf), r"episode 1 .*timestamp is not finite at step 2"),
    "nan audio": (lambda p: _set(p, "data/audio", (1, 5000), np.nan),
                  r"data/audio: 1 non-finite samples from channel 1, sample 5000 \(episode 0\)"),
    "inf audio": (lambda p: _set(p, "data/audio", (0, 70000), -np.inf), r"channel 0, sample 70000 \(episode 2\)"),
    "audio scaled to 1e30": (_audio_scaled, r"data/audio: sample \d+ of channel \d \(episode \d\) is .*e\+29.*full scale"),
    "audio as unscaled int16": (lambda p: _set(p, "data/audio", (0, 40000), 32767.0), r"divide by 32768"),
}


def test_the_clean_store_keeps_every_rule(clean):
    EpisodeStore.open(clean).verify()
    assert len(ObservationWindows(clean, *SPEC)) == 3 * STEPS


@pytest.mark.parametrize("case", list(CASES))
def test_a_broken_rule_is_refused_before_training_naming_where(copy, case):
    corrupt, where = CASES[case]
    corrupt(copy)
    # what training opens first (a control rate that is not the spec's is refused there before the rules)
    with pytest.raises(DatasetError, match="control rate" if case == "control_rate changed" else where) as err:
        ObservationWindows(copy, *SPEC)
    assert str(copy) in str(err.value)
    with pytest.raises(DatasetError, match=where):
        EpisodeStore.open(copy).verify()


@pytest.mark.parametrize("rate, field", [(1e300, "audio_rate"), (100, "audio_rate"), (5000.0, "control_rate")])
def test_rates_out_of_any_physical_range_are_refused_on_open_and_create(copy, tmp_path, rate, field):
    _attrs(copy, lambda a: a["meta"].update({field: rate}))
    with pytest.raises(DatasetError, match=re.escape(f"meta['{field}'] is {rate!r} Hz, expected")):
        EpisodeStore.open(copy)
    meta = {"control_rate": 20.0, "audio_rate": 16000, field: rate}
    with pytest.raises(DatasetError, match=rf"meta\['{field}'\]"):
        EpisodeStore.create(tmp_path / "new.zarr", meta)
    assert not (tmp_path / "new.zarr").exists()


def test_data_verify_on_the_command_line(clean, copy, capsys):
    assert main(["data", "verify", str(clean)]) == 0
    out = capsys.readouterr().out
    assert "3 episodes, 36 steps" in out and "ok" in out
    from soundact.data.identity import dataset_identity

    assert f"digest {dataset_identity(EpisodeStore.open(clean))['digest']}" in out  # what run.json records
    _shifted_boundaries(copy)
    assert main(["data", "verify", str(copy)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "timestamp goes from" in err and "Traceback" not in err


def test_short_episodes_with_a_dropped_frame_and_zero_poses_are_not_refused(tmp_path):
    """Legitimate recordings the rules must let through: a 3-step episode whose frame was dropped (one step of
    0.1 s), and a robot that stood at the zero pose for a whole (fully written) episode."""
    store = EpisodeStore.create(tmp_path / "ok.zarr", {"control_rate": 20.0, "audio_rate": 16000})
    rng = np.random.default_rng(0)
    for ts, state in ((np.array([0.0, 0.05, 0.15]), rng.standard_normal((3, 4))), (np.arange(12) / 20.0, np.zeros((12, 4)))):
        t = len(ts)
        store.append_episode(image=np.zeros((t, 8, 8, 3), np.uint8), state=state.astype(np.float32),
                             action=np.zeros((t, 3), np.float32), timestamp=ts,
                             audio=(0.1 * rng.standard_normal((2, 800 * t + 1600))).astype(np.float32),
                             audio_index=np.round(ts * 16000).astype(np.int64) + 800)
    EpisodeStore.open(tmp_path / "ok.zarr").verify()
    windows = ObservationWindows(tmp_path / "ok.zarr", *SPEC)  # and training opens it: every step an item
    assert len(windows) == 15 and windows[2]["audio"].shape == (2, 8000)
