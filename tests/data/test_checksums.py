"""Per-episode checksums (soundact.data.checksums): damage that keeps every value plausible is refused by
verify(), naming the array and the episode; a store written before the checksums still verifies, and says so."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import zarr

from fuzz.fuzz_common import run_cli
from helpers import synthetic_store
from soundact.data.checksums import ATTRIBUTE, digest
from soundact.data.store import DatasetError, EpisodeStore


@pytest.fixture(scope="module")
def long_store(tmp_path_factory):
    """Three episodes over several chunks per array (1024 steps a chunk)."""
    path = tmp_path_factory.mktemp("sums") / "ds.zarr"
    synthetic_store(path, episodes=3, steps=700, image=8)
    EpisodeStore.open(path).verify()
    return path


def _copy(src, tmp_path):
    dest = tmp_path / "ds.zarr"
    shutil.copytree(src, dest)
    return dest


def test_the_digest_is_of_dtype_shape_and_bytes():
    a = np.arange(6, dtype=np.float32)
    assert digest(a) == digest(a.copy()) == digest(a.astype(">f4"))  # byte order is normalised
    assert digest(a) != digest(a.reshape(2, 3))
    assert digest(a) != digest(a.astype(np.float64))
    b = a.copy()
    b[3] = np.nextafter(b[3], np.float32(9))
    assert digest(a) != digest(b)


def test_swapped_state_chunks_are_refused_naming_array_and_episode(long_store, tmp_path):
    p = _copy(long_store, tmp_path)
    a, b = p / "data/state/c/0/0", p / "data/state/c/1/0"
    tmp = p / "swap"
    a.rename(tmp), b.rename(a), tmp.rename(b)
    with pytest.raises(DatasetError, match=r"data/state: episode 0 \(steps 0-699\) does not match the checksum"):
        EpisodeStore.open(p).verify()


@pytest.mark.parametrize("name, index, value", [
    ("data/state", (5, 0), 0.5),  # plausible
    ("data/audio", (1, slice(100, 300)), 0.25),  # a click
    ("data/image", (1500, slice(0, 3), slice(0, 3)), 7),  # a repainted patch (episode 2)
])
def test_a_plausible_edit_is_refused(long_store, tmp_path, name, index, value):
    p = _copy(long_store, tmp_path)
    EpisodeStore.open(p).verify()
    zarr.open_group(str(p), mode="r+")[name][index] = value
    episode = 2 if name == "data/image" else 0
    with pytest.raises(DatasetError, match=rf"{name}: episode {episode} .*does not match the checksum"):
        EpisodeStore.open(p).verify()
    EpisodeStore.open(p).verify(decode=False)  # no data read, nothing compared


def test_a_lost_chunk_is_refused_even_with_the_completeness_attribute_gone(long_store, tmp_path):
    p = _copy(long_store, tmp_path)
    (p / "data/action/c/1/0").unlink()
    doc = json.loads((p / "zarr.json").read_text())
    del doc["attributes"]["every_chunk_written"]
    (p / "zarr.json").write_text(json.dumps(doc))
    with pytest.raises(DatasetError, match=r"data/action: episode 1 .*does not match the checksum"):
        EpisodeStore.open(p).verify()


def test_a_store_without_checksums_verifies_and_appending_checksums_only_the_new(tmp_path, capsys):
    p = tmp_path / "old.zarr"
    synthetic_store(p, episodes=2, steps=12)
    doc = json.loads((p / "meta/zarr.json").read_text())
    del doc["attributes"][ATTRIBUTE]  # as a store from before the checksums
    (p / "meta/zarr.json").write_text(json.dumps(doc))
    old = EpisodeStore.open(p)
    old.verify()
    assert old.episode_checksums(0) is None
    code, out, _ = run_cli(["data", "verify", str(p)], capsys)
    assert code == 0 and "checksums: 0 of 2 episodes have them" in out
    ep = old.episode(1)
    a = EpisodeStore.open(p, mode="a")
    a.append_episode(image=ep.image, state=ep.state, action=ep.action, timestamp=ep.timestamp, audio=ep.audio,
                     audio_index=ep.audio_index)
    s = EpisodeStore.open(p)
    assert s.episode_checksums(1) is None and set(s.episode_checksums(2)) == {
        "image", "state", "action", "timestamp", "audio_index", "audio"}
    s.verify()
    code, out, _ = run_cli(["data", "verify", str(p)], capsys)
    assert code == 0 and "checksums: 1 of 3 episodes have them and match" in out


def test_a_new_store_says_every_episode_matched(tmp_path, capsys):
    p = tmp_path / "ds.zarr"
    synthetic_store(p, episodes=2, steps=12)
    code, out, _ = run_cli(["data", "verify", str(p)], capsys)
    assert code == 0 and "checksums: all 2 episodes match what was written" in out


@pytest.mark.parametrize("value", ["x", [None], [1, 2], [{}, "a"]])
def test_a_garbled_checksum_attribute_is_refused_on_open(tmp_path, value):
    p = tmp_path / "ds.zarr"
    synthetic_store(p, episodes=2, steps=12)
    doc = json.loads((p / "meta/zarr.json").read_text())
    doc["attributes"][ATTRIBUTE] = value
    (p / "meta/zarr.json").write_text(json.dumps(doc))
    with pytest.raises(DatasetError, match=rf"meta attribute {ATTRIBUTE} has"):
        EpisodeStore.open(p)
