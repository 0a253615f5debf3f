"""EpisodeStore: round trips, validation, append-only writes, crash safety and clear errors on bad stores."""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import zarr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from soundact.data.store import DatasetError, EpisodeStore

META = {"control_rate": 20.0, "audio_rate": 48000, "source": "sim", "mic_layout": {"left": [0, 0.06, 0], "right": [0, -0.06, 0]}}


def make_episode(seed: int, t: int, hw=(8, 10), d=4, a=3, c=2, spb=2400, extra_audio=0) -> dict:
    rng = np.random.default_rng(seed)
    n_audio = t * spb + extra_audio
    return dict(
        image=rng.integers(0, 256, (t, *hw, 3), dtype=np.uint8),
        state=rng.standard_normal((t, d)).astype(np.float32),
        action=rng.standard_normal((t, a)).astype(np.float32),
        timestamp=np.arange(t) / 20.0,
        audio=rng.standard_normal((c, n_audio)).astype(np.float32),
        audio_index=(np.arange(t) + 1) * spb,
        info={"seed": seed, "side": "left" if seed % 2 else "right"},
    )


def assert_episode_equal(got, want: dict) -> None:
    for k in ("image", "state", "action", "timestamp", "audio", "audio_index"):
        g = getattr(got, k)
        w = np.asarray(want[k])
        assert g.shape == w.shape, k
        assert g.dtype == {"image": np.uint8, "timestamp": np.float64, "audio_index": np.int64}.get(k, np.float32), k
        np.testing.assert_array_equal(g, w.astype(g.dtype), err_msg=k)
    assert got.info == want["info"]


def test_round_trip_and_layout(tmp_path):
    p = tmp_path / "ds.zarr"
    store = EpisodeStore.create(p, META)
    eps = [make_episode(0, 5), make_episode(1, 7, extra_audio=13), make_episode(2, 1)]
    for i, ep in enumerate(eps):
        assert store.append_episode(**ep) == i
    r = EpisodeStore.open(p)
    assert r.num_episodes == 3 and len(r) == 3
    np.testing.assert_array_equal(r.episode_ends, [5, 12, 13])
    np.testing.assert_array_equal(r.audio_episode_ends, [12000, 12000 + 16813, 12000 + 16813 + 2400])
    for i, ep in enumerate(eps):
        assert_episode_equal(r.episode(i), ep)
    assert_episode_equal(r.episode(-1), eps[2])
    # the on-disk layout is the documented one; data/audio_index is global
    g = zarr.open_group(str(p), mode="r")
    assert g.attrs["format"] == "soundact-episodes" and g.attrs["version"] == 1
    assert g.attrs["meta"]["image_size"] == [8, 10] and g.attrs["meta"]["audio_channels"] == 2
    assert g.attrs["meta"]["mic_layout"] == META["mic_layout"]
    assert g["data/image"].shape == (13, 8, 10, 3) and g["data/audio"].shape == (2, 12000 + 16813 + 2400)
    np.testing.assert_array_equal(g["data/audio_index"][5:7], [12000 + 2400, 12000 + 4800])
    assert r.meta["source"] == "sim" and r.image_shape == (8, 10) and r.state_dim == 4 and r.action_dim == 3


def test_shapes_given_at_create_are_enforced(tmp_path):
    store = EpisodeStore.create(tmp_path / "a.zarr", META, image_shape=(8, 10), state_dim=4, action_dim=3, audio_channels=2)
    assert EpisodeStore.open(tmp_path / "a.zarr").num_episodes == 0
    with pytest.raises(DatasetError, match=r"image is 9x10 \(HxW\) but the dataset's images are 8x10"):
        store.append_episode(**make_episode(0, 3, hw=(9, 10)))
    with pytest.raises(DatasetError, match="state has 5 dims per step, the dataset has 4"):
        store.append_episode(**make_episode(0, 3, d=5))
    with pytest.raises(DatasetError, match="audio has 1 channels, the dataset has 2"):
        store.append_episode(**make_episode(0, 3, c=1))
    assert store.num_episodes == 0
    with pytest.raises(DatasetError, match="image_shape is"):
        EpisodeStore.create(tmp_path / "b.zarr", {**META, "image_size": [4, 4]}, image_shape=(8, 10))


def test_first_episode_fixes_inferred_shapes(tmp_path):
    store = EpisodeStore.create(tmp_path / "a.zarr", META)
    store.append_episode(**make_episode(0, 3))
    with pytest.raises(DatasetError, match="action has 2 dims per step, the dataset has 3"):
        store.append_episode(**make_episode(1, 3, a=2))


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda e: e.update(image=e["image"].astype(np.float32) / 255), "image must be uint8"),
        (lambda e: e.update(image=e["image"][..., :2]), r"image must be \[T, H, W, 3\]"),
        (lambda e: e["state"].__setitem__((2, 1), np.nan), r"state has a non-finite value nan at index \[2, 1\]"),
        (lambda e: e["audio"].__setitem__((0, 7), np.inf), "audio has a non-finite value"),
        (lambda e: e.update(action=e["action"][:4]), "action has 4 steps but image has 5"),
        (lambda e: e.update(state=e["state"].astype(np.int32)), "state must be floating point"),
        (lambda e: e.update(audio_index=e["audio_index"].astype(np.float64)), "audio_index must be integers"),
        (lambda e: e["audio_index"].__setitem__(4, 10**6), r"audio_index\[4\] = 1000000 is outside \[0, 12000\]"),
        (lambda e: e["audio_index"].__setitem__(2, 0), "audio_index must be non-decreasing; step 2"),
        (lambda e: e["timestamp"].__setitem__(3, 0.0), "timestamp must be strictly increasing; step 3"),
        (lambda e: e.update(audio=e["audio"].T), r"audio must be \[C, n\]|audio_index\[\d\]"),
        (lambda e: e.update(info={"x": object()}), "info must be JSON-serialisable"),
        (lambda e: e.update(image=e["image"][:0], state=e["state"][:0]), "at least one step"),
    ],
)
def test_append_validation(tmp_path, change, message):
    store = EpisodeStore.create(tmp_path / "a.zarr", META)
    ep = make_episode(0, 5)
    change(ep)
    with pytest.raises(DatasetError, match=message):
        store.append_episode(**ep)
    assert store.num_episodes == 0
    assert EpisodeStore.open(tmp_path / "a.zarr").num_episodes == 0


def test_float64_inputs_are_stored_as_float32(tmp_path):
    store = EpisodeStore.create(tmp_path / "a.zarr", META)
    ep = make_episode(0, 3)
    ep["state"] = ep["state"].astype(np.float64)
    store.append_episode(**ep)
    assert store.episode(0).state.dtype == np.float32


def chunk_files(p: Path) -> dict[str, bytes]:
    return {str(f.relative_to(p)): f.read_bytes() for f in p.rglob("*") if f.is_file() and f.name != "zarr.json"}


def test_append_never_rewrites_earlier_episodes(tmp_path):
    p = tmp_path / "a.zarr"
    store = EpisodeStore.create(p, META)
    # 128x128 frames: 5 frames per image chunk, so episode 0 (12 steps) owns image chunks 0 and 1 outright
    store.append_episode(**make_episode(0, 12, hw=(128, 128)))
    before_arrays = {k: np.asarray(store.array(k)[:]).tobytes() for k in ("image", "state", "action", "timestamp", "audio_index")}
    before_audio = np.asarray(store.array("audio")[:]).tobytes()
    before_files = chunk_files(p)
    store.append_episode(**make_episode(1, 9, hw=(128, 128)))
    store.append_episode(**make_episode(2, 4, hw=(128, 128)))
    after = EpisodeStore.open(p)
    for k, b in before_arrays.items():
        n = 12
        assert np.asarray(after.array(k)[:n]).tobytes() == b, k
    assert np.asarray(after.array("audio")[:, : 12 * 2400]).tobytes() == before_audio
    after_files = chunk_files(p)
    for name in ("data/image/c/0/0/0/0", "data/image/c/1/0/0/0"):
        assert before_files[name] == after_files[name], f"{name} was rewritten"


def test_reader_ignores_an_orphan_tail_and_next_append_truncates_it(tmp_path, monkeypatch):
    p = tmp_path / "a.zarr"
    store = EpisodeStore.create(p, META)
    e0, e1, e2 = make_episode(0, 6), make_episode(1, 8), make_episode(2, 3)
    store.append_episode(**e0)

    def crash(self, n_ep, n_steps):  # the arrays are written; the process dies before the commit
        raise KeyboardInterrupt("simulated crash")

    monkeypatch.setattr(EpisodeStore, "_commit", crash)
    with pytest.raises(KeyboardInterrupt):
        store.append_episode(**e1)
    monkeypatch.undo()
    g = zarr.open_group(str(p), mode="r")
    assert g["data/state"].shape[0] == 14 and g["meta/audio_episode_ends"].shape == (2,)  # the tail is there
    r = EpisodeStore.open(p)
    assert r.num_episodes == 1 and r.num_steps == 6
    assert_episode_equal(r.episode(0), e0)
    a = EpisodeStore.open(p, mode="a")
    a.append_episode(**e2)
    g = zarr.open_group(str(p), mode="r")
    assert g["data/state"].shape[0] == 9 and g["data/image"].shape[0] == 9
    assert g["data/audio"].shape[1] == 9 * 2400 and g["meta/audio_episode_ends"].shape == (2,)
    assert len(g["meta"].attrs["episode_info"]) == 2
    r = EpisodeStore.open(p)
    np.testing.assert_array_equal(r.episode_ends, [6, 9])
    assert_episode_equal(r.episode(0), e0)
    assert_episode_equal(r.episode(1), e2)


def test_next_append_truncates_before_it_writes(tmp_path, monkeypatch):
    p = tmp_path / "a.zarr"
    store = EpisodeStore.create(p, META)
    store.append_episode(**make_episode(0, 6))
    monkeypatch.setattr(EpisodeStore, "_commit", lambda self, n_ep, n_steps: (_ for _ in ()).throw(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        store.append_episode(**make_episode(1, 8))  # leaves an 8-step orphan tail
    monkeypatch.undo()
    a = EpisodeStore.open(p, mode="a")
    image = a.array("image")
    real_setitem = type(image).__setitem__

    def fail_on_image(arr, key, value):
        if arr.shape[1:] == (8, 10, 3):
            raise KeyboardInterrupt("crash writing the image")
        return real_setitem(arr, key, value)

    monkeypatch.setattr(type(image), "__setitem__", fail_on_image)
    with pytest.raises(KeyboardInterrupt):
        a.append_episode(**make_episode(2, 3))
    monkeypatch.undo()
    g = zarr.open_group(str(p), mode="r")
    # the tail went first: arrays not yet reached by the second append hold exactly the committed steps
    assert g["data/state"].shape[0] == 6 and g["data/audio"].shape[1] == 6 * 2400
    assert g["meta/audio_episode_ends"].shape == (1,) and len(g["meta"].attrs["episode_info"]) == 1
    assert EpisodeStore.open(p).num_episodes == 1


class _Crash(BaseException):
    pass


def _count_writes(monkeypatch, crash_at: int) -> list[int]:
    """Make the ``crash_at``-th zarr write (chunk write, resize or attribute update) raise."""
    from zarr.core.array import Array
    from zarr.core.attributes import Attributes

    calls = [0]

    def wrap(fn):
        def inner(*args, **kwargs):
            calls[0] += 1
            if calls[0] == crash_at:
                raise _Crash(f"crash at write {crash_at}")
            return fn(*args, **kwargs)

        return inner

    monkeypatch.setattr(Array, "__setitem__", wrap(Array.__setitem__))
    monkeypatch.setattr(Array, "resize", wrap(Array.resize))
    monkeypatch.setattr(Attributes, "__setitem__", wrap(Attributes.__setitem__))
    return calls


def test_number_of_writes_per_append(tmp_path, monkeypatch):
    store = EpisodeStore.create(tmp_path / "a.zarr", META)
    store.append_episode(**make_episode(0, 4))
    calls = _count_writes(monkeypatch, crash_at=-1)
    store.append_episode(**make_episode(1, 4))
    # 6 data arrays resized and written, 2 boundaries resized and written, the info and checksums updates
    assert calls[0] == 18


@pytest.mark.parametrize("crash_at", range(1, 19))
def test_crash_at_any_write_leaves_a_readable_store(tmp_path, monkeypatch, crash_at):
    p = tmp_path / "a.zarr"
    store = EpisodeStore.create(p, META)
    e0, e1, e2 = make_episode(0, 5), make_episode(1, 7, extra_audio=5), make_episode(2, 2)
    store.append_episode(**e0)
    _count_writes(monkeypatch, crash_at)
    with pytest.raises(_Crash):
        store.append_episode(**e1)
    monkeypatch.undo()
    r = EpisodeStore.open(p)
    # only the 17th and last write (the commit's chunk) would make the episode visible
    assert r.num_episodes == 1
    assert_episode_equal(r.episode(0), e0)
    a = EpisodeStore.open(p, mode="a")
    a.append_episode(**e2)
    r = EpisodeStore.open(p)
    np.testing.assert_array_equal(r.episode_ends, [5, 7])
    np.testing.assert_array_equal(r.audio_episode_ends, [12000, 12000 + 4800])
    assert_episode_equal(r.episode(0), e0)
    assert_episode_equal(r.episode(1), e2)
    g = zarr.open_group(str(p), mode="r")
    assert g["data/audio"].shape == (2, 16800) and g["data/action"].shape == (7, 3)


def test_open_errors(tmp_path):
    with pytest.raises(DatasetError, match="no such dataset"):
        EpisodeStore.open(tmp_path / "missing.zarr")
    (tmp_path / "plain").mkdir()
    with pytest.raises(DatasetError, match="not a zarr v3 group"):
        EpisodeStore.open(tmp_path / "plain")
    zarr.open_group(str(tmp_path / "other.zarr"), mode="w").attrs["format"] = "something-else"
    with pytest.raises(DatasetError, match="not a soundact dataset .*'something-else'"):
        EpisodeStore.open(tmp_path / "other.zarr")
    p = tmp_path / "a.zarr"
    EpisodeStore.create(p, META).append_episode(**make_episode(0, 4))
    g = zarr.open_group(str(p), mode="r+")
    g.attrs["version"] = 99
    with pytest.raises(DatasetError, match="version 99 is not supported"):
        EpisodeStore.open(p)
    with pytest.raises(DatasetError, match="already exists"):
        EpisodeStore.create(p, META)
    with pytest.raises(DatasetError, match="meta needs 'audio_rate'"):
        EpisodeStore.create(tmp_path / "b.zarr", {"control_rate": 20.0})


def test_inconsistent_arrays_are_reported(tmp_path):
    p = tmp_path / "dataset.zarr"
    store = EpisodeStore.create(p, META)
    store.append_episode(**make_episode(0, 10))
    store.append_episode(**make_episode(1, 10))
    g = zarr.open_group(str(p), mode="r+")
    g["data/image"].resize((17, 8, 10, 3))
    with pytest.raises(DatasetError, match=r"dataset.zarr: meta/episode_ends says 20 steps but data/image has 17"):
        EpisodeStore.open(p)
    g["data/image"].resize((20, 8, 10, 3))
    g["data/audio"].resize((2, 100))
    with pytest.raises(DatasetError, match="audio_episode_ends says 48000 audio samples but data/audio has 100"):
        EpisodeStore.open(p)
    shutil.rmtree(p / "data" / "state")
    with pytest.raises(DatasetError, match="missing array.*data/state"):
        EpisodeStore.open(p)


def test_read_only_and_bad_indices(tmp_path):
    p = tmp_path / "a.zarr"
    EpisodeStore.create(p, META).append_episode(**make_episode(0, 4))
    r = EpisodeStore.open(p)
    with pytest.raises(DatasetError, match="opened read-only"):
        r.append_episode(**make_episode(1, 4))
    with pytest.raises(DatasetError, match="episode 1 out of range .*1 episodes"):
        r.episode(1)
    with pytest.raises(DatasetError, match="no array data/depth"):
        r.array("depth")


def test_pickles_by_path(tmp_path):
    p = tmp_path / "a.zarr"
    ep = make_episode(0, 4)
    EpisodeStore.create(p, META).append_episode(**ep)
    clone = pickle.loads(pickle.dumps(EpisodeStore.open(p)))
    assert_episode_equal(clone.episode(0), ep)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.integers(1, 9), st.integers(0, 3000)), min_size=1, max_size=4))
def test_any_sequence_of_episodes_round_trips(tmp_path_factory, shape_list):
    p = tmp_path_factory.mktemp("h") / "a.zarr"
    store = EpisodeStore.create(p, META)
    eps = []
    for i, (t, extra) in enumerate(shape_list):
        ep = make_episode(i, t, spb=97, extra_audio=extra)
        eps.append(ep)
        store.append_episode(**ep)
    r = EpisodeStore.open(p)
    np.testing.assert_array_equal(r.episode_ends, np.cumsum([t for t, _ in shape_list]))
    for i, ep in enumerate(eps):
        assert_episode_equal(r.episode(i), ep)
