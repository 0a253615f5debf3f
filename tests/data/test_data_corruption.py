"""Damaged datasets: a deleted, truncated or garbage chunk, or silent audio, is a DatasetError naming the array
and the episodes, raised when the dataset is opened for training rather than trained on as blank frames."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from helpers import synthetic_store
from soundact import SoundactError
from soundact.data.store import DatasetError, EpisodeStore
from soundact.data.windows import ObservationWindows
from soundact.specs import ActionSpec, ObservationSpec

# 64x64 images: 21 frames per chunk, so 3 episodes of 12 steps span two image chunks (rows 0-20 and 21-35);
# 48 kHz audio, 28800 samples per episode: two audio chunks of 65536 samples (episodes 0-2 and episode 2)
SPEC = (ObservationSpec(image_size=32, audio_seconds=0.5, audio_rate=16000), ActionSpec())


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    path = tmp_path_factory.mktemp("clean") / "ds.zarr"
    synthetic_store(path, episodes=3, steps=12, image=64, audio_rate=48000)
    return path


@pytest.fixture
def copy(clean, tmp_path):
    path = tmp_path / "ds.zarr"
    shutil.copytree(clean, path)
    return path


def test_the_clean_store_verifies_and_its_layout_is_the_one_these_tests_damage(clean):
    store = EpisodeStore.open(clean)
    store.verify()
    assert len(ObservationWindows(store, *SPEC)) == 36
    for chunk in ("data/image/c/0/0/0/0", "data/image/c/1/0/0/0", "data/audio/c/0/0", "data/audio/c/0/1",
                  "data/state/c/0/0", "data/timestamp/c/0", "meta/episode_ends/c/0"):
        assert (clean / chunk).is_file(), chunk
    assert not (clean / "data/image/c/2/0/0/0").exists()


@pytest.mark.parametrize("chunk, array, where", [
    ("data/image/c/1/0/0/0", "data/image", r"rows 21-35, episodes 1-2"),
    ("data/image/c/0/0/0/0", "data/image", r"rows 0-20, episodes 0-1"),
    ("data/audio/c/0/1", "data/audio", r"samples 65536-86399, episode 2\)"),
    ("data/state/c/0/0", "data/state", r"rows 0-35, episodes 0-2"),
    ("data/action/c/0/0", "data/action", r"rows 0-35, episodes 0-2"),
])
def test_a_deleted_chunk_is_refused_on_open_for_training(copy, chunk, array, where):
    (copy / chunk).unlink()
    # zarr alone reads the hole as its fill value without complaint: the failure this check exists for
    assert EpisodeStore.open(copy).episode(2).image.shape == (12, 64, 64, 3)
    with pytest.raises(DatasetError, match=where) as err:
        ObservationWindows(copy, *SPEC)
    msg = str(err.value)
    assert f"{array}: chunk file {chunk} " in msg and "is missing" in msg and str(copy) in msg


def damage(path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "empty":
        path.write_bytes(b"")
    else:
        path.write_bytes(np.random.default_rng(0).integers(0, 256, len(data), dtype=np.uint8).tobytes())


@pytest.mark.parametrize("chunk, array, episodes", [
    ("data/image/c/0/0/0/0", "data/image", "episodes 0-1"),
    ("data/audio/c/0/0", "data/audio", "episodes 0-2"),
    ("data/state/c/0/0", "data/state", "episodes 0-2"),
    ("data/audio_index/c/0", "data/audio_index", "episodes 0-2"),
])
@pytest.mark.parametrize("how", ["truncated", "garbage", "empty"])
def test_a_truncated_or_garbage_chunk_is_refused(copy, chunk, array, episodes, how):
    damage(copy / chunk, how)
    with pytest.raises(DatasetError, match="cannot be decoded") as err:
        EpisodeStore.open(copy).verify()
    msg = str(err.value)
    assert f"{array}: chunk file {chunk} " in msg and episodes in msg
    with pytest.raises(DatasetError, match=array):
        ObservationWindows(copy, *SPEC)


@pytest.mark.parametrize("chunk, array", [("data/image/c/0/0/0/0", "data/image"), ("data/audio/c/0/0", "data/audio"),
                                          ("data/state/c/0/0", "data/state")])
def test_reading_a_garbage_chunk_without_verifying_is_a_dataset_error_too(copy, chunk, array):
    damage(copy / chunk, "garbage")
    store = EpisodeStore.open(copy)
    with pytest.raises(DatasetError, match=rf"{array} \(episode 1\) cannot be read: a chunk file is truncated or corrupt"):
        store.episode(1)
    with pytest.raises(DatasetError, match=array):
        if array == "data/audio":
            store.read_audio(0, 10)
        else:
            store.read_steps(array.split("/")[1], 0, 5)


def test_a_garbage_episode_ends_chunk_is_a_dataset_error_on_open(copy):
    damage(copy / "meta/episode_ends/c/0", "garbage")
    with pytest.raises(DatasetError, match="meta/episode_ends cannot be read"):
        EpisodeStore.open(copy)


def silent_store(path, silent: set[int], episodes: int = 4):
    rng = np.random.default_rng(1)
    store = EpisodeStore.create(path, {"control_rate": 20.0, "audio_rate": 16000})
    for e in range(episodes):
        audio = np.zeros((2, 12 * 800), np.float32) if e in silent else rng.standard_normal((2, 12 * 800)).astype(np.float32)
        store.append_episode(image=rng.integers(0, 255, (12, 24, 24, 3), dtype=np.uint8),
                             state=rng.standard_normal((12, 4)).astype(np.float32),
                             action=rng.standard_normal((12, 3)).astype(np.float32),
                             timestamp=np.arange(12) / 20.0, audio=audio, audio_index=(np.arange(12) + 1) * 800)
    return store


@pytest.mark.parametrize("silent, listed", [({1}, "1 of 4 episodes (episode 1)"),
                                             ({0, 3}, "2 of 4 episodes (episodes 0, 3)"),
                                             ({0, 1, 2, 3}, "4 of 4 episodes (episodes 0, 1, 2, 3)")])
def test_audio_that_is_all_zeros_is_refused_naming_the_episodes(tmp_path, silent, listed):
    silent_store(tmp_path / "ds.zarr", silent)
    with pytest.raises(DatasetError, match=r"data/audio is all zeros \(or empty\) in " + listed.replace("(", r"\(").replace(")", r"\)")):
        ObservationWindows(tmp_path / "ds.zarr", *SPEC)
    # a policy that does not hear may train on it
    assert len(ObservationWindows(tmp_path / "ds.zarr", *SPEC, silent_audio=True)) == 48


def test_one_loud_sample_is_enough_and_verify_can_be_skipped(tmp_path):
    store = silent_store(tmp_path / "ds.zarr", set(), episodes=2)
    # an episode that is silent but for its very last sample is not silent
    path = tmp_path / "b.zarr"
    b = EpisodeStore.create(path, store.meta)
    ep = store.episode(0).arrays()
    ep["audio"] = np.zeros_like(ep["audio"])
    ep["audio"][1, -1] = 1e-3
    b.append_episode(**ep)
    EpisodeStore.open(path).verify()
    (path / "data/image/c/0/0/0/0").unlink()
    ObservationWindows(path, *SPEC, verify=False)  # the caller's choice: no check, no error
    with pytest.raises(DatasetError, match="is missing"):
        EpisodeStore.open(path).verify(decode=False)


def test_training_on_a_damaged_dataset_stops_before_writing_anything(copy, tmp_path):
    from helpers import tiny_spec
    from soundact.train.trainer import train

    (copy / "data/audio/c/0/1").unlink()
    with pytest.raises(SoundactError, match="data/audio: chunk file data/audio/c/0/1"):
        train(tiny_spec("audio_only"), copy, tmp_path / "run", max_steps=1, progress=False)
    assert not (tmp_path / "run").exists()
    assert issubclass(DatasetError, SoundactError) and issubclass(DatasetError, ValueError)
    assert os.path.isdir(copy)
