"""Stereo audio through a LeRobot dataset folder into the plugin's batch, without LeRobot: soundact export ->
LeRobot v3 folder + WAVs -> the plugin's frame table, windows and batch, compared with soundact's own windows."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from lerobot_policy_soundact.audio_windows import AudioWindows
from lerobot_policy_soundact.batch import policy_images, soundact_batch
from lerobot_policy_soundact.dataset_audio import audio_layout, check_audio
from lerobot_policy_soundact.dataset_frames import FrameTable
from lerobot_policy_soundact.spec_mapping import PluginConfigError
from soundact.data.windows import ObservationWindows


def _plugin(root, spec, **audio_kw):
    info = json.loads((root / "meta" / "info.json").read_text())
    layout = audio_layout(root, info, info["total_episodes"], **audio_kw)
    check_audio(spec, layout, root)
    frames = FrameTable.from_dataset(root, info, layout)
    return layout, frames, AudioWindows(layout, frames, spec.observation)


def _global_index(store, e: int, t: int) -> int:
    starts = np.concatenate([[0], store.episode_ends[:-1]])
    return int(starts[e] + t)


def test_the_export_names_its_audio(exported):
    _, root = exported()
    info = json.loads((root / "meta" / "info.json").read_text())
    layout = audio_layout(root, info, 2)
    assert layout is not None
    assert [p.name for p in layout.files] == ["episode_000000.wav", "episode_000001.wav"]
    assert (layout.sample_rate, layout.channels, layout.index_column) == (16000, 2, "audio_index")


@pytest.mark.parametrize("rate", [16000, 48000])
def test_a_left_only_tone_arrives_on_the_left_only_bit_exact(exported, spec, rate):
    """Every frame's batch audio equals soundact's own training window, bit for bit; the right channel is exactly
    zero; at the spec's own rate the left channel is the recording's samples themselves."""
    store, root = exported(audio_rate=rate)
    _, frames, windows = _plugin(root, spec)
    ours = ObservationWindows(store, spec.observation, spec.action, in_memory=True)
    s = spec.observation.audio_samples
    heard = 0
    for i in range(len(ours)):
        e, t = ours.index(i)
        want = ours[i]
        idx = torch.tensor([_global_index(store, e, t)])
        frames_u8 = torch.from_numpy(store.episode(e).image[max(t - 1, 0): t + 1])
        if t == 0:
            frames_u8 = frames_u8.repeat(2, 1, 1, 1)
        batch = {"index": idx, "observation.state": want["state"][None],
                 "observation.images.wrist": (frames_u8.permute(0, 3, 1, 2).float() / 255.0)[None]}
        got = soundact_batch(batch, spec, image_key="observation.images.wrist", audio=windows, with_action=False)
        assert got["audio"].shape == (1, 2, s)
        assert torch.equal(got["audio"][0], want["audio"]), f"episode {e} step {t}: audio differs"
        assert torch.count_nonzero(got["audio"][0, 1]) == 0, f"episode {e} step {t}: sound leaked into the right"
        assert torch.equal(got["image"][0], want["image"]), f"episode {e} step {t}: image differs"
        as_u8 = policy_images(frames_u8.permute(0, 3, 1, 2)[None], spec.observation.image_size, "k", 2)
        assert torch.equal(as_u8[0], want["image"]), f"episode {e} step {t}: uint8 frames give other images"
        heard += int(torch.count_nonzero(got["audio"][0, 0]) > 0)
        if rate == spec.observation.audio_rate:
            a0 = int(store.audio_episode_ends[e - 1]) if e else 0
            end = int(store.episode(e).audio_index[t])
            raw = store.read_audio(a0 + max(end - s, 0), a0 + end)[0]
            assert np.array_equal(got["audio"][0, 0, s - len(raw):].numpy(), raw)
    assert heard == len(ours), "every window of the tone should hear it"


def test_a_plain_lerobot_folder_with_wavs_gives_what_its_import_gives(exported, spec, tmp_path):
    """A LeRobot dataset soundact did not write (no 'audio' entry, WAVs elsewhere, sample 0 at an offset): the plugin's
    windows equal those of the store ``soundact data import-lerobot`` makes of it, with the same flags."""
    from soundact.data.bridges.lerobot import import_lerobot

    _, root = exported(audio_rate=48000, left_only=False)
    info = json.loads((root / "meta" / "info.json").read_text())
    info.pop("audio")
    info.pop("soundact_meta")
    (root / "meta" / "info.json").write_text(json.dumps(info))
    wavs = shutil.move(str(root / "audio"), str(tmp_path / "wavs"))
    offset = 0.013
    layout, _, windows = _plugin(root, spec, audio_dir=wavs, audio_offset_s=offset)
    assert layout.index_column is None
    imported = import_lerobot(root, tmp_path / "imported.zarr", audio_dir=wavs, audio_offset=offset)
    ours = ObservationWindows(imported, spec.observation, spec.action, in_memory=True)
    for i in range(len(ours)):
        e, t = ours.index(i)
        got = windows.windows([_global_index(imported, e, t)])[0]
        assert torch.equal(got, ours[i]["audio"]), f"episode {e} step {t}"
    assert torch.count_nonzero(got[1]) > 0  # both channels carry their own signal


def test_a_dataset_without_audio_for_a_spec_that_hears(exported, spec):
    _, root = exported()
    info = json.loads((root / "meta" / "info.json").read_text())
    info.pop("audio")
    assert audio_layout(root, info, 2) is None
    with pytest.raises(PluginConfigError, match=r"dataset audio: the spec .* has an audio encoder .* no 'audio' entry"):
        check_audio(spec, None, root)


def test_a_mono_recording_for_a_stereo_encoder(exported, spec):
    _, root = exported(channels=1)
    with pytest.raises(PluginConfigError, match=r"dataset audio channels: .* mono recording.*audio_channels = 2"):
        _plugin(root, spec)


def test_a_rate_below_the_specs(exported, spec):
    _, root = exported(audio_rate=8000)
    with pytest.raises(PluginConfigError, match=r"sample_rate: .* 8000 Hz, below the spec's observation\.audio_rate 16000"):
        _plugin(root, spec)


def test_an_index_column_at_another_rate_than_the_files(exported, spec):
    _, root = exported()
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    info["audio"]["sample_rate"] = 44100
    path.write_text(json.dumps(info))
    with pytest.raises(PluginConfigError, match=r"16000 Hz but the dataset's audio_index counts samples at 44100 Hz"):
        _plugin(root, spec)


def test_missing_wav_files_are_listed(exported, spec):
    _, root = exported()
    (root / "audio" / "episode_000001.wav").unlink()
    with pytest.raises(PluginConfigError, match=r"1 of 2 episodes have no audio file \(episode 1: "):
        _plugin(root, spec)


def test_a_pattern_without_the_episode_placeholder(exported, spec):
    _, root = exported()
    with pytest.raises(PluginConfigError, match=r"policy\.audio_pattern: .* cannot be filled in"):
        _plugin(root, spec, audio_dir="audio", audio_pattern="ep_{episode}.wav")


def test_held_starts_are_not_targets(exported):
    store, root = exported(hold_steps=3)
    info = json.loads((root / "meta" / "info.json").read_text())
    frames = FrameTable.from_dataset(root, info, None)
    index = np.arange(store.num_steps)
    target = frames.is_target(index)
    starts = np.concatenate([[0], store.episode_ends[:-1]])
    expected = np.ones(store.num_steps, bool)
    for s in starts:
        expected[s: s + 3] = False
    assert np.array_equal(target, expected)
    with pytest.raises(PluginConfigError, match=r"batch 'index': frame 999 is not in the dataset"):
        frames.is_target(np.array([999]))
