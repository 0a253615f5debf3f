"""The synchroniser on synthetic recordings whose true timing is known: latency, jitter, dropped samples."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torchaudio.functional as AF
from hypothesis import given, settings
from hypothesis import strategies as st

from soundact.data.store import EpisodeStore
from soundact.data.sync import AudioBlocks, Stream, SyncConfig, SyncError, synchronize

LAT = {"video": 0.17, "audio": 0.23, "pose": 0.0, "gripper": 0.0}
V0, P0, G0, A0 = 0.0, 0.013, 0.02, -0.5  # true start times: the gripper starts last, so t0 = 0.02
RATE = 48000
BLOCK = 800


def pose_at(t):
    t = np.asarray(t, dtype=np.float64)
    return np.stack([1 + 0.2 * t, 2 - 0.3 * t, 0.5 + 0.1 * t], axis=-1)


def recording(
    duration=3.0,
    *,
    video_jitter=0.0,
    audio_jitter=0.0,
    drop_frames=(),
    drop_blocks=(),
    drop_pose=(),
    audio_signal=None,
    seed=0,
):
    """Streams as a rig would log them: host timestamps = true time + latency (+ jitter)."""
    rng = np.random.default_rng(seed)
    n_v = int(duration * 60)
    iv = np.array([i for i in range(n_v) if i not in set(drop_frames)])
    frames = np.zeros((len(iv), 4, 4, 3), np.uint8)
    frames[:, 0, 0, 0] = iv % 256  # each frame carries its own index
    frames[:, 0, 0, 1] = iv // 256
    tv = V0 + iv / 60 + LAT["video"] + rng.uniform(-video_jitter, video_jitter, len(iv))

    n_blocks = int((duration - A0) * RATE / BLOCK)
    if audio_signal is None:
        idx = np.arange(n_blocks * BLOCK, dtype=np.float64)
        signal = np.stack([idx, -idx]).astype(np.float32)  # sample i holds i: alignment is readable off the values
    else:
        signal = audio_signal(A0 + np.arange(n_blocks * BLOCK) / RATE)
    keep = [b for b in range(n_blocks) if b not in set(drop_blocks)]
    blocks = [signal[:, b * BLOCK : (b + 1) * BLOCK] for b in keep]
    ta = A0 + np.array(keep) * BLOCK / RATE + LAT["audio"] + rng.uniform(-audio_jitter, audio_jitter, len(keep))

    ip = np.array([i for i in range(int(duration * 100)) if i not in set(drop_pose)])
    tp = P0 + ip / 100
    ig = np.arange(int(duration * 30))
    tg = G0 + ig / 30
    return dict(
        video=Stream(tv, frames),
        audio=AudioBlocks(ta, blocks, RATE),
        pose=Stream(tp, pose_at(tp)),
        gripper=Stream(tg, ig.astype(np.float64)),
    )


def frame_index(image):
    return image[:, 0, 0, 0].astype(int) + 256 * image[:, 0, 0, 1].astype(int)


def test_exact_alignment_with_latency():
    ep = synchronize(**recording(), config=SyncConfig(latency=LAT))
    t0 = G0
    n = len(ep.state)
    # last grid point <= min(last video 2.9833, last pose 3.003, last gripper 3.0033, last audio): 2.97; one fewer step
    assert n == math.floor((min(179 / 60, P0 + 2.99, G0 + 89 / 30) - t0) * 20 + 1e-9)
    k = np.arange(n)
    tk = t0 + k / 20
    assert ep.t0 == pytest.approx(t0, abs=1e-12)
    np.testing.assert_allclose(ep.timestamp, k / 20, atol=1e-12)
    # the latest frame at or before t_k: t_k * 60 = 1.2 + 3k
    np.testing.assert_array_equal(frame_index(ep.image), 3 * k + 1)
    np.testing.assert_allclose(ep.state[:, :3], pose_at(tk), atol=1e-6)
    np.testing.assert_array_equal(ep.state[:, 3], np.floor((tk - G0) * 30 + 1e-9))  # held gripper index
    np.testing.assert_allclose(ep.action, np.tile([0.01, -0.015, 0.005], (n, 1)), atol=1e-6)
    # audio: the first sample at or after t_k is (t_k - A0) * 48000 = 24960 + 2400 k; no pre-roll
    np.testing.assert_array_equal(ep.audio_index, 2400 * k)
    assert ep.audio_rate == RATE
    np.testing.assert_array_equal(ep.audio[0, :5], 24960 + np.arange(5))
    np.testing.assert_array_equal(ep.audio[0, ep.audio_index[1:] - 1], 24960 + 2400 * k[1:] - 1)
    np.testing.assert_array_equal(ep.audio[1], -ep.audio[0])
    # the stream runs to the last grid point: the whole of the last step's interval
    assert ep.audio.shape[1] == 2400 * n
    assert ep.info["dropped"] == {"video": 0, "pose": 0, "gripper": 0} and ep.info["audio_gaps"] == []


def test_ignoring_the_latency_misaligns_by_it():
    ep = synchronize(**recording(), config=SyncConfig(latency={"audio": 0.23}))
    # video timestamps now 0.17 s late: t0 = 0.17 and the frame at t_k = 0.17 + k/20 is 3k (exactly on a frame)
    assert ep.t0 == pytest.approx(0.17)
    np.testing.assert_array_equal(frame_index(ep.image)[:5], 3 * np.arange(5))


def test_pre_roll_keeps_audio_before_the_first_step():
    ep = synchronize(**recording(), config=SyncConfig(latency=LAT, audio_pre_roll=0.25))
    np.testing.assert_array_equal(ep.audio_index[:3], 12000 + 2400 * np.arange(3))
    assert ep.audio[0, 0] == 24960 - 12000


@pytest.mark.parametrize("mode", ["previous", "nearest"])
def test_jittered_timestamps(mode):
    ep = synchronize(
        **recording(video_jitter=0.002, audio_jitter=0.003, seed=3), config=SyncConfig(latency=LAT, image_mode=mode)
    )
    k = np.arange(len(ep.state))
    # frame 3k+1 is 3.3 ms before t_k, beyond the 2 ms jitter: both rules still pick it
    np.testing.assert_array_equal(frame_index(ep.image), 3 * k + 1)
    # block-stamp jitter averages out: the audio grid is off by well under a millisecond
    first = ep.audio[0, 0]
    assert abs(first - 24960) < 0.0005 * RATE
    np.testing.assert_array_equal(np.diff(ep.audio_index), 2400)
    assert ep.info["audio_gaps"] == []


def test_nearest_frame_versus_previous():
    rec = recording()
    # shift the video 10 ms later: frame 3k+1 is then 6.7 ms after t_k, frame 3k 10 ms before it
    rec["video"].timestamps = rec["video"].timestamps + 0.01
    prev = synchronize(**rec, config=SyncConfig(latency=LAT, image_mode="previous"))
    near = synchronize(**rec, config=SyncConfig(latency=LAT, image_mode="nearest"))
    # t0 = 0.02; frames (corrected) at i/60 + 0.01: frame 1 at 0.0267 is after t0, frame 0 at 0.01 before
    assert prev.t0 == pytest.approx(0.02) and near.t0 == pytest.approx(0.02)
    k = np.arange(len(prev.state))
    np.testing.assert_array_equal(frame_index(prev.image), 3 * k)  # 10 ms before t_k
    np.testing.assert_array_equal(frame_index(near.image), 3 * k + 1)  # 6.7 ms after t_k


def test_dropped_frames_and_pose_samples_within_tolerance():
    drop_frames = (31, 32, 33, 34)  # 83 ms gap, under the 0.1 s tolerance
    drop_pose = (50, 51, 52)  # 40 ms, under 0.05 s
    ep = synchronize(**recording(drop_frames=drop_frames, drop_pose=drop_pose), config=SyncConfig(latency=LAT))
    k = np.arange(len(ep.state))
    tk = G0 + k / 20
    kept = np.array([i for i in range(180) if i not in drop_frames])
    want = np.array([kept[kept / 60 <= t + 1e-9].max() for t in tk])
    # the drop shows: steps 10 and 11 (frames 31 and 34 at t = 0.52, 0.57 s) fall back to frame 30
    assert list(want[9:13]) == [28, 30, 30, 37]
    np.testing.assert_array_equal(frame_index(ep.image), want)
    np.testing.assert_allclose(ep.state[:, :3], pose_at(tk), atol=1e-6)  # linear: interpolation is exact
    assert ep.info["dropped"]["video"] == 4 and ep.info["dropped"]["pose"] == 3


def test_gap_beyond_tolerance_is_an_error():
    with pytest.raises(SyncError, match=r"video: no sample for 0\.183 s .*longest tolerated gap 0\.100 s"):
        synchronize(**recording(drop_frames=range(40, 50)), config=SyncConfig(latency=LAT))
    with pytest.raises(SyncError, match="pose: no sample for 0.110 s"):
        synchronize(**recording(drop_pose=range(100, 110)), config=SyncConfig(latency=LAT))
    # a gap outside the episode's span (before t0) does not matter
    rec = recording()
    rec["video"] = Stream(np.concatenate([[-5.0], rec["video"].timestamps]), np.concatenate([rec["video"].values[:1], rec["video"].values]))
    synchronize(**rec, config=SyncConfig(latency=LAT))


def test_dropped_audio_block_becomes_silence_in_place():
    ep = synchronize(**recording(drop_blocks=(60,)), config=SyncConfig(latency=LAT))
    # block 60 held samples 48000..48799; in the episode stream (starting at sample 24960) that is 23040..23839
    np.testing.assert_array_equal(ep.audio[:, 23040:23840], 0)
    np.testing.assert_array_equal(ep.audio[0, 23040 - 3 : 23040], 48000 - np.arange(3, 0, -1))
    np.testing.assert_array_equal(ep.audio[0, 23840:23843], 48800 + np.arange(3))  # alignment survives the gap
    np.testing.assert_array_equal(ep.audio_index, 2400 * np.arange(len(ep.state)))
    assert ep.info["audio_gaps"] == [{"at_sample": 48000, "samples": 800}]


def test_dropped_audio_with_jitter_is_still_placed():
    ep = synchronize(**recording(drop_blocks=(60, 61), audio_jitter=0.002, seed=5), config=SyncConfig(latency=LAT))
    gaps = ep.info["audio_gaps"]
    assert len(gaps) == 1 and abs(gaps[0]["samples"] - 1600) <= 48  # the 2 lost blocks, to within 1 ms
    first = int(ep.audio[0, 0])  # global index of the episode's first sample
    at = gaps[0]["at_sample"] - first  # where the silence starts, in the episode
    assert at == 48000 - first and int(ep.audio[0, at - 1]) == 47999
    np.testing.assert_array_equal(ep.audio[:, at : at + gaps[0]["samples"]], 0)
    after = at + gaps[0]["samples"]
    assert int(ep.audio[0, after]) == 49600  # the next block follows the silence
    np.testing.assert_array_equal(np.diff(ep.audio[0, after:]), 1)


def test_long_audio_dropout_is_an_error():
    with pytest.raises(SyncError, match=r"audio: 0\.083 s of audio missing before block 55 .*at most 0\.050 s"):
        synchronize(**recording(drop_blocks=range(55, 60)), config=SyncConfig(latency=LAT))


def test_audio_resampled_as_a_stream():
    f = 440.0
    sig = lambda t: np.stack([np.sin(2 * np.pi * f * t), 0.5 * np.cos(2 * np.pi * f * t)]).astype(np.float32)  # noqa: E731
    rec = recording(audio_signal=sig)
    ep = synchronize(**rec, config=SyncConfig(latency=LAT, audio_rate=16000))
    assert ep.audio_rate == 16000
    np.testing.assert_array_equal(ep.audio_index, 800 * np.arange(len(ep.state)))
    # sample j is at true time t0 + j / 16000 (t0 = 0.02 is on the 16 kHz grid from A0)
    t = G0 + np.arange(ep.audio.shape[1]) / 16000
    np.testing.assert_allclose(ep.audio, sig(t), atol=2e-3)
    # it is the whole stream resampled, then cut: the same as torchaudio on the concatenated blocks
    full = AF.resample(torch.from_numpy(np.concatenate(rec["audio"].blocks, axis=1)), RATE, 16000).numpy()
    np.testing.assert_allclose(ep.audio, full[:, 8320 : 8320 + ep.audio.shape[1]], atol=1e-6)
    # not cut first: resampling only the episode's span would ring at its start
    cut = AF.resample(torch.from_numpy(np.concatenate(rec["audio"].blocks, axis=1)[:, 24960:]), RATE, 16000).numpy()
    assert np.abs(cut[:, :4] - sig(t[:4])).max() > 0.01


def test_orientation_is_slerped_and_the_action_is_its_change():
    rec = recording()
    tp = rec["pose"].timestamps
    w = 0.8  # rad/s about z
    quat = np.stack([np.zeros_like(tp), np.zeros_like(tp), np.sin(w * tp / 2), np.cos(w * tp / 2)], axis=1)
    rec["pose"] = Stream(tp, np.concatenate([pose_at(tp), quat], axis=1))
    ep = synchronize(**rec, config=SyncConfig(latency=LAT, gripper_in_action=True))
    tk = G0 + np.arange(len(ep.state)) / 20
    assert ep.state.shape[1] == 8 and ep.action.shape[1] == 7
    np.testing.assert_allclose(ep.state[:, 5], np.sin(w * tk / 2), atol=1e-6)
    np.testing.assert_allclose(ep.action[:, 3:6], np.tile([0, 0, w / 20], (len(tk), 1)), atol=1e-6)
    np.testing.assert_array_equal(ep.action[:, 6], np.floor((tk + 0.05 - G0) * 30 + 1e-9))


def test_resize_and_write_to_a_store(tmp_path):
    rec = recording(duration=1.5)
    ep = synchronize(**rec, config=SyncConfig(latency=LAT, image_size=(2, 2)))
    assert ep.image.shape[1:] == (2, 2, 3)
    store = EpisodeStore.create(tmp_path / "real.zarr", {"control_rate": 20.0, "audio_rate": 48000, "source": "real"})
    ep.append_to(store)
    got = EpisodeStore.open(tmp_path / "real.zarr").episode(0)
    np.testing.assert_array_equal(got.audio_index, ep.audio_index)
    np.testing.assert_array_equal(got.audio, ep.audio)
    assert got.info["latency"] == LAT
    wrong = EpisodeStore.create(tmp_path / "w.zarr", {"control_rate": 20.0, "audio_rate": 16000})
    with pytest.raises(SyncError, match="dataset's audio is at 16000 Hz, this episode's at 48000 Hz"):
        ep.append_to(wrong)


def test_bad_streams():
    rec = recording(duration=1.0)
    bad = dict(rec, video=Stream(rec["video"].timestamps[::-1].copy(), rec["video"].values))
    with pytest.raises(SyncError, match="video: timestamps must increase"):
        synchronize(**bad)
    bad = dict(rec, pose=Stream(rec["pose"].timestamps, rec["pose"].values[:, :2]))
    with pytest.raises(SyncError, match=r"pose: values must be \[N, 3\] or \[N, 7\]"):
        synchronize(**bad)
    bad = dict(rec, gripper=Stream(rec["gripper"].timestamps + 10, rec["gripper"].values))
    with pytest.raises(SyncError, match="the streams overlap for 0.000 s"):
        synchronize(**bad)
    with pytest.raises(SyncError, match="unknown stream"):
        synchronize(**rec, config=SyncConfig(latency={"camera": 0.1}))


@settings(max_examples=15, deadline=None)
@given(
    lat_v=st.floats(0.0, 0.3),
    lat_a=st.floats(0.0, 0.3),
    shift=st.floats(0.0, 1 / 60 - 1e-4),
)
def test_any_latency_pair_aligns_streams(lat_v, lat_a, shift):
    """Whatever the rig's latencies, correcting them recovers the true alignment of frames and samples."""
    rec = recording(duration=1.5)
    rec["video"].timestamps = rec["video"].timestamps - LAT["video"] + lat_v + shift
    rec["audio"].timestamps = rec["audio"].timestamps - LAT["audio"] + lat_a
    ep = synchronize(**rec, config=SyncConfig(latency={"video": lat_v, "audio": lat_a}))
    tk = ep.t0 + np.arange(len(ep.state)) / 20
    want_frames = np.floor((tk - shift) * 60 + 1e-6).astype(int)
    np.testing.assert_array_equal(frame_index(ep.image), want_frames)
    want_first = np.ceil((tk - A0) * RATE - 1e-6).astype(int)
    np.testing.assert_array_equal(ep.audio[0, 0] + ep.audio_index, want_first)
