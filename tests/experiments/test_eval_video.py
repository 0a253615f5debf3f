"""`soundact eval --video`: an mp4 with the stereo track the policy heard and L/R level meters; GIF fallback."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from helpers import synthetic_store, tiny_spec
from soundact.experiments.evaluate import block_levels_db, draw_meters, evaluate, save_video

av = pytest.importorskip("av")
RATE, FPS, BLOCK = 48000, 20, 2400


def _episode(n_frames, left=0.5, right=0.05):
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (32, 32, 3), dtype=np.uint8) for _ in range(n_frames)]
    t = np.arange(n_frames * BLOCK) / RATE
    tone = np.sin(2 * np.pi * 440 * t).astype(np.float32)
    track = np.stack([left * tone, right * tone])
    return frames, [track[:, i * BLOCK:(i + 1) * BLOCK] for i in range(n_frames)]


def _read(path):
    with av.open(str(path)) as c:
        assert len(c.streams.video) == 1 and len(c.streams.audio) == 1
        v, a = c.streams.video[0], c.streams.audio[0]
        info = {"video_frames": v.frames, "size": (v.width, v.height), "channels": a.channels, "rate": a.rate}
        pcm = np.concatenate([f.to_ndarray() for f in c.decode(audio=0)], axis=1)
    with av.open(str(path)) as c:
        images = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    return info, pcm, images


def test_the_mp4_holds_the_frames_and_the_stereo_track_at_its_duration(tmp_path):
    frames, blocks = _episode(30)
    path = save_video(frames, tmp_path / "ep.mp4", fps=FPS, audio=blocks, audio_rate=RATE)
    assert path == tmp_path / "ep.mp4" and not list(tmp_path.glob(".*tmp*"))
    info, pcm, images = _read(path)
    assert info["channels"] == 2 and info["rate"] == RATE
    assert len(images) == 30 and info["size"][1] >= 256  # scaled up for the meters
    # 30 frames at 20 fps: 1.5 s of sound (AAC pads to whole 1024-sample frames)
    assert 30 * BLOCK <= pcm.shape[1] <= 30 * BLOCK + 2048
    rms = np.sqrt(np.mean(pcm**2, axis=1))
    assert rms[0] == pytest.approx(0.5 / np.sqrt(2), rel=0.05) and rms[1] == pytest.approx(0.05 / np.sqrt(2), rel=0.1)


def test_the_meters_show_the_louder_channel_higher():
    frame = np.zeros((32, 32, 3), np.uint8)
    levels = block_levels_db(np.stack([0.5 * np.ones(BLOCK), 0.01 * np.ones(BLOCK)]))
    assert levels == pytest.approx([-6.02, -40.0], abs=0.01)
    img = draw_meters(frame, levels)
    assert img.shape[0] % 2 == 0 and img.shape[1] % 2 == 0 and img.shape[0] >= 256
    panel = img[:, 256:]  # right of the scaled-up 256 px frame
    lit = (panel.max(axis=2) > 150).sum(axis=0)  # coloured pixels per column
    half = panel.shape[1] // 2
    assert lit[:half].max() > 2 * lit[half:].max() > 0
    assert block_levels_db(np.zeros((2, 10)))[0] == -60.0  # silence sits at the floor, not -inf


def test_a_gif_path_or_no_pyav_falls_back_to_a_gif(tmp_path, monkeypatch):
    frames, blocks = _episode(4)
    assert save_video(frames, tmp_path / "a.gif", audio=blocks, audio_rate=RATE) == tmp_path / "a.gif"
    assert (tmp_path / "a.gif").read_bytes()[:6] == b"GIF89a"
    monkeypatch.setitem(sys.modules, "av", None)  # import av now raises ImportError
    assert save_video(frames, tmp_path / "b.mp4", audio=blocks, audio_rate=RATE) == tmp_path / "b.gif"
    assert (tmp_path / "b.gif").read_bytes()[:6] == b"GIF89a" and not (tmp_path / "b.mp4").exists()
    with pytest.raises(ValueError, match="4 frames but 3 audio blocks"):
        save_video(frames, tmp_path / "c.mp4", audio=blocks[:3], audio_rate=RATE)


def test_eval_writes_the_first_episode_with_what_the_policy_heard(tmp_path):
    from soundact.checkpoint import load_policy
    from soundact.train.trainer import train

    synthetic_store(tmp_path / "data.zarr")
    train(tiny_spec("ours"), tmp_path / "data.zarr", tmp_path / "run", max_steps=1, progress=False,
          tensorboard=False)
    policy = load_policy(tmp_path / "run")
    report = evaluate(policy, "in_distribution", image_size=32, max_episodes=1, max_episode_steps=12,
                      progress=False, video=tmp_path / "ep.mp4")
    info, pcm, images = _read(tmp_path / "ep.mp4")
    frames = report.episodes[0].steps + 1  # the reset's observation, then one per step
    assert len(images) == frames and info["channels"] == 2 and info["rate"] == RATE
    assert frames * BLOCK <= pcm.shape[1] <= frames * BLOCK + 2048
    assert np.abs(pcm).max() > 1e-3  # the simulator's sound, not silence
