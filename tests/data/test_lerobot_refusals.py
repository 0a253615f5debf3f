"""What a LeRobot import refuses beyond a readable folder: each damaged LeRobot folder is refused
with a message naming the file and field, and nothing is written at --out."""

from __future__ import annotations

import json
import shutil

import pytest

from fuzz.fuzz_common import assert_cli_refused, run_cli
from helpers import synthetic_store

pq = pytest.importorskip("pyarrow.parquet")
pa = pytest.importorskip("pyarrow")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("lr")
    store = synthetic_store(root / "ds.zarr", episodes=3, steps=12)
    from soundact.data.bridges.lerobot.exporter import export_lerobot

    export_lerobot(store.path, root / "lr", video=False)
    return root / "lr"


def _info(root, edit):
    doc = json.loads((root / "meta/info.json").read_text())
    edit(doc)
    (root / "meta/info.json").write_text(json.dumps(doc))


def _frames(root, edit):
    path = root / "data/chunk-000/file-000.parquet"
    pq.write_table(edit(pq.read_table(path)), path)


def _episodes(root, edit):
    path = root / "meta/episodes/chunk-000/file-000.parquet"
    pq.write_table(edit(pq.read_table(path)), path)


def _set(table, name, change):
    values = table.column(name).to_pylist()
    change(values)
    return table.set_column(table.schema.get_field_index(name), name, pa.array(values))


def _nan_state(values):
    values[14] = [float("nan")] + list(values[14][1:])


def _huge_action(values):
    values[3] = [values[3][0], 1e30, values[3][2]]


def _truncate_wav(path):
    from soundact.data.bridges.wav import read_wav, write_wav

    rate, audio = read_wav(path, "test")
    write_wav(path, audio[:, : audio.shape[1] // 3], rate)


DAMAGES = {
    "a shape that is not a list": (lambda r: _info(r, lambda d: d["features"]["observation.state"].__setitem__(
        "shape", "4")), r"features\['observation.state'\] shape must be a list of positive integers, got '4'"),
    "total_episodes disagreeing": (lambda r: _info(r, lambda d: d.__setitem__("total_episodes", 0)),
                                   r"total_episodes is 0 but meta/episodes lists 3 episodes"),
    "an audio index column that is not a feature": (
        lambda r: _info(r, lambda d: d["audio"].__setitem__("index_column", 3)),
        r"audio.index_column must name one of the features, got 3"),
    "an audio path outside the folder": (
        lambda r: _info(r, lambda d: d["audio"].__setitem__("path", "../../etc/{episode_index}.wav")),
        r"audio.path must be a file pattern inside the dataset folder"),
    "an episode range that does not span its length": (
        lambda r: _episodes(r, lambda t: _set(t, "dataset_from_index", lambda v: v.__setitem__(0, v[0] + 5))),
        r"episode 0: dataset_from_index 5 to dataset_to_index 12 does not span its length 12"),
    "a NaN state": (lambda r: _frames(r, lambda t: _set(t, "observation.state", _nan_state)),
                    r"column 'observation.state' \(the state\) of episode 1 has the value nan at frame 2, entry 0: not "
                    r"finite"),
    "an absurd action": (lambda r: _frames(r, lambda t: _set(t, "action", _huge_action)),
                         r"column 'action' \(the action\) of episode 0 has the value 1e\+30 at frame 3, entry 1"),
    "the audio index column gone": (lambda r: (_frames(r, lambda t: t.drop_columns(["audio_index"])),
                                               _info(r, lambda d: d["features"].pop("audio_index"))),
                                    r"audio.index_column must name one of the features, got 'audio_index'"),
    "channels disagreeing with the WAVs": (lambda r: _info(r, lambda d: d["audio"].__setitem__("channels", 3)),
                                           r"has 2 channels, info.json's audio.channels says 3"),
    "a sample format that is not WAV's": (
        lambda r: _info(r, lambda d: d["audio"].__setitem__("sample_format", "mp3")),
        r"audio.sample_format must be one of \['float32', 'int16'\], got 'mp3'"),
    "an fps beyond the store's limit": (lambda r: _info(r, lambda d: d.__setitem__("fps", 1e9)),
                                        r"info.json: fps must be a number of frames per second in \(0, 1000\]"),
    "a listed feature's column gone": (lambda r: _frames(r, lambda t: t.drop_columns(["timestamp"])),
                                       r"no column for the feature\(s\) 'timestamp' that .*info.json lists"),
    "a truncated WAV": (lambda r: _truncate_wav(r / "audio/episode_000002.wav"),
                        r"episode 2: audio file .*episode_000002.wav has \d+ samples, but the frame table's "
                        r"audio_index at frame \d+ is"),
    "a timestamp going back": (
        lambda r: _frames(r, lambda t: _set(t, "timestamp", lambda v: v.__setitem__(18, v[17] - 1.0))),
        r"column 'timestamp' of episode 1 must be finite and increase frame by frame; it goes from 0.2500 s at "
        r"frame 5 to"),
}


@pytest.mark.parametrize("case", list(DAMAGES))
def test_a_damaged_lerobot_folder_is_refused_naming_the_field(exported, tmp_path, capsys, case):
    damage, message = DAMAGES[case]
    root = tmp_path / "lr"
    shutil.copytree(exported, root)
    damage(root)
    err = assert_cli_refused(["data", "import-lerobot", str(root), "--out", str(tmp_path / "s.zarr")], capsys,
                             "data")
    assert __import__("re").search(message, err), err
    assert ".partial" not in err  # the staged store beside --out is never what a message names
    assert not (tmp_path / "s.zarr").exists()


@pytest.mark.parametrize("key", ["timestamp", "frame_index", "index", "audio_index"])
def test_a_bookkeeping_column_is_not_a_state_or_action(exported, tmp_path, capsys, key):
    err = assert_cli_refused(["data", "import-lerobot", str(exported), "--out", str(tmp_path / "s.zarr"),
                              "--action-key", key], capsys, "data")
    assert f"{key!r} is one of LeRobot's bookkeeping columns" in err


def test_an_unknown_pixel_format_is_refused_and_writes_nothing(tmp_path, capsys):
    pytest.importorskip("av")
    store = synthetic_store(tmp_path / "ds.zarr", episodes=1, steps=4)
    err = assert_cli_refused(["data", "export-lerobot", str(store.path), str(tmp_path / "lr"), "--pix-fmt",
                              "nonsense"], capsys, "data")
    assert "pix_fmt 'nonsense' cannot be used" in err and not (tmp_path / "lr").exists()
    code, _, _ = run_cli(["data", "export-lerobot", str(store.path), str(tmp_path / "lr")], capsys)
    assert code == 0  # the same export with the default pixel format works


def test_an_import_that_breaks_a_store_rule_leaves_the_user_s_store_whole(exported, tmp_path, capsys):
    """The staged store is verified before it replaces anything: silent WAVs (which no column check sees) must
    not replace the user's store, even with --overwrite."""
    from fuzz.fuzz_common import snapshot
    from soundact.data.bridges.wav import read_wav, write_wav

    root = tmp_path / "lr"
    shutil.copytree(exported, root)
    wav = root / "audio/episode_000001.wav"
    rate, audio = read_wav(wav, "test")
    write_wav(wav, 0 * audio, rate)
    mine = synthetic_store(tmp_path / "mine.zarr", episodes=2, steps=12, seed=4).path
    before = snapshot(mine)
    err = assert_cli_refused(["data", "import-lerobot", str(root), "--out", str(mine), "--overwrite"], capsys, "data")
    assert "breaks a rule of the store's format, so nothing was written" in err and "all zeros" in err
    assert snapshot(mine) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lr", "mine.zarr"]  # no staged leftovers
