"""ObservationWindows: the exact content of every part of an item, padding at both ends, spec checks."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
import torchaudio.functional as AF
from hypothesis import given, settings
from hypothesis import strategies as st

from soundact.data.store import DatasetError, EpisodeStore
from soundact.data.windows import ObservationWindows, WindowResampler
from soundact.specs import ActionSpec, ObservationSpec

LENGTHS = (30, 45)  # steps per episode
# the ramp's samples are i * RAMP: a power of two keeps every value exact, and the samples stay at a float audio
# scale (a store's audio peaks at most 100 times full scale, or verify() refuses it)
RAMP = 2.0**-16


def build(path, rate=16000, spb=800, c=2, hw=(16, 16), lengths=LENGTHS, signal="ramp", infos=None):
    """Episode e, step t: frame pixels = 10 e + t, state = [e, t, 2t, 3t], action = [t, 10 t, 100 e];
    audio sample i of an episode = i * RAMP (ramp, channel 1 negated) or a slow sine; audio_index[t] = (t + 1) spb."""
    store = EpisodeStore.create(path, {"control_rate": 20.0, "audio_rate": rate})
    for e, T in enumerate(lengths):
        t = np.arange(T)
        image = np.broadcast_to((10 * e + t).astype(np.uint8)[:, None, None, None], (T, *hw, 3)).copy()
        n = T * spb
        if signal == "ramp":
            x = ((np.arange(n) + 1000 * e) * RAMP).astype(np.float32)
            audio = np.stack([x, -x] + [x * 0 + k for k in range(2, c)])[:c]
        else:
            tt = np.arange(n) / rate
            audio = np.stack([np.sin(2 * np.pi * 220 * tt), np.cos(2 * np.pi * 150 * tt)]).astype(np.float32)
        store.append_episode(
            image=image,
            state=np.stack([np.full(T, e), t, 2 * t, 3 * t], axis=1).astype(np.float32),
            action=np.stack([t, 10 * t, np.full(T, 100 * e)], axis=1).astype(np.float32),
            timestamp=t / 20.0,
            audio=audio,
            audio_index=(t + 1) * spb,
            info=(infos or {}).get(e, {}),
        )
    return store


@pytest.fixture
def store16(tmp_path):
    return build(tmp_path / "a.zarr")


def spec(**kw):
    obs = {k: kw.pop(k) for k in list(kw) if k in ObservationSpec.model_fields}
    return ObservationSpec(**{"image_size": 16, "audio_seconds": 0.5, **obs}), ActionSpec(**kw)


def test_item_shapes_and_index(store16):
    ds = ObservationWindows(store16, *spec())
    assert len(ds) == sum(LENGTHS)
    item = ds[31]
    assert ds.index(31) == (1, 1)
    assert item["image"].shape == (2, 3, 16, 16) and item["image"].dtype == torch.float32
    assert item["state"].shape == (2, 4) and item["state"].dtype == torch.float32
    assert item["audio"].shape == (2, 8000) and item["audio"].dtype == torch.float32
    assert item["action"].shape == (16, 3) and item["action_is_pad"].shape == (16,)
    assert int(item["episode"]) == 1 and int(item["step"]) == 1


def test_images_and_states_end_at_t_and_repeat_the_first_step(store16):
    ds = ObservationWindows(store16, *spec(n_obs_steps=3))
    for i, (e, steps) in {0: (0, [0, 0, 0]), 1: (0, [0, 0, 1]), 7: (0, [5, 6, 7]), 30 + 44: (1, [42, 43, 44])}.items():
        item = ds[i]
        want = torch.tensor([10 * e + s for s in steps], dtype=torch.float32) / 255
        assert torch.equal(item["image"], want[:, None, None, None].expand(3, 3, 16, 16))
        assert torch.equal(item["state"], torch.tensor([[e, s, 2 * s, 3 * s] for s in steps], dtype=torch.float32))


def test_uint8_and_resized_images(store16):
    ds = ObservationWindows(store16, *spec(image_size=24), image_dtype="uint8")
    img = ds[5]["image"]
    assert img.dtype == torch.uint8 and img.shape == (2, 3, 24, 24)
    # constant frames stay constant when resized
    assert torch.equal(img[0], torch.full((3, 24, 24), 4, dtype=torch.uint8))
    assert torch.equal(img[1], torch.full((3, 24, 24), 5, dtype=torch.uint8))


def test_audio_window_is_the_exact_slice_with_zero_padding_at_the_start(store16):
    ds = ObservationWindows(store16, *spec())  # 0.5 s at 16 kHz = 8000 samples; 800 samples per step
    S = 8000
    for t in (0, 3, 9, 10, 29):
        e_idx = (t + 1) * 800
        a = ds[t]["audio"]
        pad = max(S - e_idx, 0)
        assert torch.equal(a[:, :pad], torch.zeros(2, pad))  # zeros exactly before the episode's first sample
        ramp = torch.arange(max(e_idx - S, 0), e_idx, dtype=torch.float32) * RAMP
        assert torch.equal(a[0, pad:], ramp) and torch.equal(a[1, pad:], -ramp)
    # the second episode's window never reaches into the first's audio
    a = ds[30]["audio"]
    assert torch.equal(a[:, : S - 800], torch.zeros(2, S - 800))
    assert torch.equal(a[0, S - 800 :], (1000 + torch.arange(800, dtype=torch.float32)) * RAMP)


def test_action_trajectory_and_padding(store16):
    ds = ObservationWindows(store16, *spec(horizon=16))
    item = ds[3]
    t = torch.arange(3, 19, dtype=torch.float32)
    assert torch.equal(item["action"], torch.stack([t, 10 * t, torch.zeros(16)], 1))
    assert not item["action_is_pad"].any()
    item = ds[30 + 40]  # episode 1, step 40 of 45: steps 40..44 real, 11 padded
    assert torch.equal(item["action_is_pad"], torch.arange(16) >= 5)
    t = torch.arange(40, 45, dtype=torch.float32)
    assert torch.equal(item["action"][:5], torch.stack([t, 10 * t, torch.full((5,), 100.0)], 1))
    assert torch.equal(item["action"][5:], torch.zeros(11, 3))
    rep = ObservationWindows(store16, *spec(horizon=16), action_pad="repeat")[30 + 40]["action"]
    assert torch.equal(rep[5:], torch.tensor([44.0, 440.0, 100.0]).expand(11, 3))


def test_fewer_channels_and_state_dims_take_the_first(tmp_path):
    store = build(tmp_path / "a.zarr", c=3)
    ds = ObservationWindows(store, *spec(audio_channels=1, state_dim=2))
    item = ds[12]
    assert item["audio"].shape == (1, 8000) and item["state"].shape == (2, 2)
    assert torch.equal(item["audio"][0, -3:], torch.tensor([10397.0, 10398.0, 10399.0]) * RAMP)
    assert torch.equal(item["state"][1], torch.tensor([0.0, 12.0]))
    assert ds.lowdim_arrays()["state"].shape == (75, 2)


def test_resampled_window_equals_the_whole_stream_resampled(tmp_path):
    store = build(tmp_path / "a.zarr", rate=48000, spb=2400, signal="sine")
    ds = ObservationWindows(store, *spec(audio_seconds=1.0))  # 16000 samples at 16 kHz
    ep = store.episode(1)
    full = AF.resample(torch.from_numpy(ep.audio), 48000, 16000)
    for t in (0, 4, 6, 7, 20, 44):
        j1 = (t + 1) * 800  # (t + 1) * 2400 at 48 kHz
        a = ds[30 + t]["audio"]
        lo = max(j1 - 16000, 0)
        assert torch.equal(a[:, : 16000 - (j1 - lo)], torch.zeros(2, 16000 - (j1 - lo)))
        torch.testing.assert_close(a[:, 16000 - (j1 - lo) :], full[:, lo:j1], atol=2e-6, rtol=0)
    # and it is the sine at 16 kHz (away from the episode's edges)
    a = ds[30 + 30]["audio"]
    tt = (np.arange(31 * 800 - 16000, 31 * 800)) / 16000
    np.testing.assert_allclose(a[0].numpy(), np.sin(2 * np.pi * 220 * tt), atol=2e-3)


@settings(max_examples=40, deadline=None)
@given(orig=st.sampled_from([48000, 44100, 32000, 16000]), n=st.integers(1, 5000), j1=st.integers(-200, 6000), length=st.integers(1, 3000))
def test_window_resampler_matches_whole_stream(orig, n, j1, length):
    rng = np.random.default_rng(abs(n + j1))
    x = rng.standard_normal((2, n)).astype(np.float32)
    rs = WindowResampler(orig, 16000)
    full = AF.resample(torch.from_numpy(x), orig, 16000) if orig != 16000 else torch.from_numpy(x)
    got = rs.span(lambda a, b: x[:, a:b], n, j1 - length, j1)
    want = torch.zeros(2, length)
    for k, j in enumerate(range(j1 - length, j1)):
        if 0 <= j < full.shape[1]:
            want[:, k] = full[:, j]
    # float32 sums in a different order: ~1e-5 on unit-variance noise; a misaligned window is off by O(1)
    torch.testing.assert_close(got, want, atol=5e-5, rtol=0)


def test_spec_mismatches_fail_up_front(tmp_path, store16):
    with pytest.raises(DatasetError, match="spec asks for 3 audio channels but the dataset has 2"):
        ObservationWindows(store16, *spec(audio_channels=3))
    with pytest.raises(DatasetError, match="spec asks for state_dim 5 but the dataset's state has 4 dims"):
        ObservationWindows(store16, *spec(state_dim=5))
    with pytest.raises(DatasetError, match="spec's action dim is 2 but the dataset's actions have 3 dims"):
        ObservationWindows(store16, *spec(dim=2))
    with pytest.raises(DatasetError, match="audio is at 16000 Hz; the spec's audio_rate 24000 Hz would need upsampling"):
        ObservationWindows(store16, *spec(audio_rate=24000))
    with pytest.raises(DatasetError, match="20.0 Hz control rate, the spec expects 10.0 Hz"):
        ObservationWindows(store16, *spec(control_rate=10.0))
    with pytest.raises(DatasetError, match="episode 7 out of range"):
        ObservationWindows(store16, *spec(), episodes=[0, 7])
    EpisodeStore.create(tmp_path / "empty.zarr", {"control_rate": 20.0, "audio_rate": 16000})
    with pytest.raises(DatasetError, match="has no episodes"):
        ObservationWindows(tmp_path / "empty.zarr", *spec())
    with pytest.raises(DatasetError, match="no such dataset"):
        ObservationWindows(tmp_path / "nope.zarr", *spec())


def test_episode_selection_and_pickling(store16):
    ds = ObservationWindows(store16, *spec(), episodes=[1])
    assert len(ds) == 45 and ds.index(0) == (1, 0)
    clone = pickle.loads(pickle.dumps(ds))  # what a DataLoader worker gets
    a, b = ds[17], clone[17]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_dataloader_batches(store16):
    loader = torch.utils.data.DataLoader(ObservationWindows(store16, *spec()), batch_size=4, shuffle=False)
    batch = next(iter(loader))
    assert batch["image"].shape == (4, 2, 3, 16, 16) and batch["audio"].shape == (4, 2, 8000)
    assert torch.equal(batch["step"], torch.arange(4))


@pytest.mark.parametrize("rate, spb", [(48000, 2400), (16000, 800)])
def test_in_memory_items_equal_the_on_disk_items(tmp_path, rate, spb):
    store = build(tmp_path / "m.zarr", rate=rate, spb=spb, signal="sine")
    obs, act = spec(audio_seconds=1.0)
    disk, mem = ObservationWindows(store, obs, act), ObservationWindows(store, obs, act, in_memory=True)
    for i in range(0, len(disk), 7):
        a, b = disk[i], mem[i]
        assert a.keys() == b.keys()
        for k in a:
            torch.testing.assert_close(a[k], b[k], atol=2e-6, rtol=0, msg=f"item {i}, {k}")


def test_the_steps_of_a_held_start_are_history_not_targets(tmp_path):
    """A memory setting's held start (info hold_steps): its "stay" is the env's, so no item starts there; the items
    after it still see those steps in their windows."""
    store = build(tmp_path / "held.zarr", infos={1: {"hold_steps": 20}})
    ds = ObservationWindows(store, *spec(n_obs_steps=2))
    assert len(ds) == LENGTHS[0] + LENGTHS[1] - 20
    assert [ds.index(i) for i in range(LENGTHS[0], LENGTHS[0] + 2)] == [(1, 20), (1, 21)]
    first = ds[LENGTHS[0]]
    assert first["state"][:, 1].tolist() == [19.0, 20.0]  # the window reaches back into the held steps
    assert first["action"][0, 0] == 20.0
    bad = build(tmp_path / "bad.zarr", infos={0: {"hold_steps": -3}})
    with pytest.raises(DatasetError, match="episode 0's info has hold_steps -3; expected an int >= 0"):
        ObservationWindows(bad, *spec())
