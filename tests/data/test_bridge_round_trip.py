"""Export -> import is the identity on every array of a store, by property over random stores (PNG images, float
audio): episodes that start late or step off the control grid, audio indices shifted within a step, any dims."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from soundact.data.store import EpisodeStore

pytest.importorskip("pyarrow")
from soundact.data.bridges.lerobot import export_lerobot, import_lerobot  # noqa: E402

ARRAYS = ("image", "state", "action", "timestamp", "audio", "audio_index")


@st.composite
def stores(draw):
    rate = draw(st.sampled_from([8000, 16000]))
    per_step = rate // 20
    episodes = []
    for _ in range(draw(st.integers(1, 3))):
        t = draw(st.integers(2, 6))
        t0 = draw(st.sampled_from([0.0, 0.5, draw(st.floats(0.0, 2.0))]))
        jitter = np.array(draw(st.lists(st.floats(0.0, 0.004), min_size=t, max_size=t)))
        shift = draw(st.integers(0, per_step // 2))
        extra = draw(st.integers(0, per_step))
        episodes.append((t, t0, jitter, shift, extra, draw(st.integers(0, 2**31 - 1))))
    dims = (draw(st.integers(1, 3)), draw(st.integers(1, 3)))
    return rate, per_step, dims, episodes


def _build(path: Path, rate, per_step, dims, episodes) -> EpisodeStore:
    store = EpisodeStore.create(path, {"control_rate": 20.0, "audio_rate": rate, "source": "property"})
    for t, t0, jitter, shift, extra, seed in episodes:
        rng = np.random.default_rng(seed)
        n = t * per_step + extra
        store.append_episode(
            image=rng.integers(0, 256, (t, 8, 8, 3), dtype=np.uint8),
            state=rng.uniform(-1, 1, (t, dims[0])).astype(np.float32),
            action=rng.uniform(-0.02, 0.02, (t, dims[1])).astype(np.float32),
            timestamp=t0 + np.arange(t) / 20.0 + jitter,
            audio=rng.uniform(-0.9, 0.9, (2, n)).astype(np.float32),
            audio_index=(np.arange(t) + 1) * per_step - shift,
            info={"seed": seed},
        )
    return store


def _same(a: EpisodeStore, b: EpisodeStore) -> None:
    assert b.num_episodes == a.num_episodes
    np.testing.assert_array_equal(b.episode_ends, a.episode_ends)
    np.testing.assert_array_equal(b.audio_episode_ends, a.audio_episode_ends)
    assert b.audio_rate == a.audio_rate and b.control_rate == a.control_rate
    for e in range(a.num_episodes):
        ea, eb = a.episode(e), b.episode(e)
        for name in ARRAYS:
            np.testing.assert_array_equal(getattr(eb, name), getattr(ea, name), err_msg=f"episode {e}: {name}")
        assert eb.info["seed"] == ea.info["seed"]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(stores())
def test_export_then_import_gives_back_every_array(case):
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        store = _build(root / "s.zarr", *case)
        lr = export_lerobot(store, root / "lr", video=False)
        _same(store, import_lerobot(lr, root / "back.zarr"))
        # the exported WAVs named explicitly (moved, or pointed at): the same, not shifted by a step
        _same(store, import_lerobot(lr, root / "back2.zarr", audio_dir=lr / "audio"))


def test_an_explicit_audio_offset_recomputes_the_indices_from_the_timestamps(tmp_path):
    store = _build(tmp_path / "s.zarr", 16000, 800, (2, 2), [(4, 0.5, np.zeros(4), 0, 0, 1)])
    lr = export_lerobot(store, tmp_path / "lr", video=False)
    back = import_lerobot(lr, tmp_path / "b.zarr", audio_offset=0.45)  # sample 0 at 0.45 s: one step before
    np.testing.assert_array_equal(back.episode(0).audio_index, store.episode(0).audio_index)
    np.testing.assert_array_equal(back.episode(0).timestamp, store.episode(0).timestamp)
