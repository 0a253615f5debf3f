"""Noise sources: WAV folders (resampled, downmixed, cropped/looped, clear errors) and synthesised clips."""

from __future__ import annotations

import struct
import wave
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from soundact import SoundactError
from soundact.audio import AudioFileError
from soundact.augment.noise_sources import (
    SYNTH_KINDS,
    TARGET_RMS,
    FolderNoise,
    NoiseFolderNotFoundError,
    NoiseSourceError,
    SynthNoise,
    WavFormatError,
    crop_or_loop,
    read_wav,
)
from soundact.augment.params import NoiseSourceParams


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def write_wav(path: Path, data: np.ndarray, rate: int, width: int = 2) -> Path:
    """Integer PCM through the stdlib: ``data`` float in [-1, 1], [frames] or [frames, channels]."""
    path.parent.mkdir(parents=True, exist_ok=True)
    data = np.atleast_2d(data.T).T if data.ndim == 1 else data
    if width == 1:
        raw = np.clip(np.round(data * 127 + 128), 0, 255).astype(np.uint8).tobytes()
    elif width == 3:
        ints = np.clip(np.round(data * 2**23), -(2**23), 2**23 - 1).astype("<i4")
        raw = b"".join(struct.pack("<i", v)[:3] for v in ints.reshape(-1))
    else:
        ints = np.clip(np.round(data * 2**15), -(2**15), 2**15 - 1).astype("<i2")
        raw = ints.tobytes()
    with wave.open(str(path), "wb") as w:
        w.setnchannels(data.shape[1])
        w.setsampwidth(width)
        w.setframerate(rate)
        w.writeframes(raw)
    return path


def sine(freq: float, seconds: float, rate: int, amp: float = 0.5) -> np.ndarray:
    t = np.arange(int(round(seconds * rate))) / rate
    return amp * np.sin(2 * np.pi * freq * t)


def peak_hz(x: torch.Tensor, rate: int) -> float:
    spec = torch.fft.rfft(x.double() * torch.hann_window(x.numel(), dtype=torch.float64)).abs()
    return float(torch.fft.rfftfreq(x.numel(), 1 / rate)[spec.argmax()])


# -- folder sources ---------------------------------------------------------------------------------------
def test_a_44k1_wav_comes_out_at_48k_with_the_right_duration_and_frequency(tmp_path):
    write_wav(tmp_path / "clip.wav", sine(1000.0, 0.5, 44100), 44100)
    src = FolderNoise(tmp_path, 48000, normalize="none")
    clip = src.clip(0)
    assert clip.shape == (24000,)  # 0.5 s at 48 kHz
    f = peak_hz(clip, 48000)
    assert abs(f - 1000.0) <= 2.0  # one bin is 2 Hz; unresampled it would read as 1088 Hz
    assert abs(clip.abs().max().item() - 0.5) < 0.01  # the level is kept with normalize none
    # a request longer than the file loops it; a shorter one crops it
    assert src.sample(48000, gen(0)).shape == (48000,)
    assert src.sample(1000, gen(0)).shape == (1000,)


def test_the_mistake_the_resampling_avoids_is_real(tmp_path):
    # what ManiWAV did: 44.1 kHz samples read as 48 kHz shift a 1 kHz tone to ~1088 Hz
    raw = torch.from_numpy(sine(1000.0, 0.5, 44100))
    assert abs(peak_hz(raw, 48000) - 1000 * 48000 / 44100) < 3


def test_same_rate_files_are_not_resampled_and_stereo_is_averaged(tmp_path):
    left, right = sine(500.0, 0.1, 16000, 0.4), sine(500.0, 0.1, 16000, 0.2)
    write_wav(tmp_path / "a" / "st.wav", np.stack([left, right], 1), 16000)
    clip = FolderNoise(tmp_path, 16000, normalize="none").clip(0)
    expected = torch.from_numpy(np.round(left * 2**15) / 2**15 / 2 + np.round(right * 2**15) / 2**15 / 2).float()
    torch.testing.assert_close(clip, expected, rtol=0, atol=1e-6)


@pytest.mark.parametrize("width", [1, 2, 3])
def test_integer_widths_decode_to_the_same_scale(tmp_path, width):
    x = sine(300.0, 0.05, 8000, 0.75)
    write_wav(tmp_path / f"w{width}.wav", x, 8000, width)
    data, rate = read_wav(tmp_path / f"w{width}.wav")
    assert rate == 8000 and data.shape == (x.size, 1) and data.dtype == np.float32
    np.testing.assert_allclose(data[:, 0], x, atol=2.0 / 2 ** (8 * width - 1) + 1e-6)


def test_float_wav_decodes(tmp_path):
    from scipy.io import wavfile

    x = sine(300.0, 0.05, 8000, 0.9).astype(np.float32)
    wavfile.write(tmp_path / "f.wav", 8000, x)
    data, _ = read_wav(tmp_path / "f.wav")
    np.testing.assert_array_equal(data[:, 0], x)


@pytest.mark.parametrize("normalize,check", [("rms", lambda c: c.pow(2).mean().sqrt()), ("peak", lambda c: c.abs().max())])
def test_normalisation(tmp_path, normalize, check):
    write_wav(tmp_path / "q.wav", sine(700.0, 0.2, 16000, 0.05), 16000)
    level = check(FolderNoise(tmp_path, 16000, normalize=normalize).clip(0)).item()
    assert abs(level - (TARGET_RMS if normalize == "rms" else 1.0)) < 1e-4


def test_folder_search_is_recursive_and_case_insensitive(tmp_path):
    write_wav(tmp_path / "x" / "y" / "deep.WAV", sine(100, 0.01, 8000), 8000)
    write_wav(tmp_path / "top.wav", sine(100, 0.01, 8000), 8000)
    (tmp_path / "notes.txt").write_text("not audio")
    src = FolderNoise(tmp_path, 8000)
    assert sorted(p.name for p in src.files) == ["deep.WAV", "top.wav"]


def make_esc50(root: Path) -> None:
    rows = [("1-1-A-0.wav", "dog"), ("1-2-A-0.wav", "dog"), ("1-3-A-1.wav", "rooster"), ("2-1-A-2.wav", "rain")]
    for name, _ in rows:
        write_wav(root / "audio" / name, sine(440, 0.05, 44100), 44100)
    write_wav(root / "audio" / "not-listed.wav", sine(440, 0.05, 44100), 44100)
    (root / "meta").mkdir()
    lines = ["filename,fold,target,category,esc10,src_file,take"]
    lines += [f"{n},1,{i},{c},False,x,A" for i, (n, c) in enumerate(rows)]
    (root / "meta" / "esc50.csv").write_text("\n".join(lines) + "\n")


def test_esc50_layout_uses_the_csv_and_filters_categories(tmp_path):
    make_esc50(tmp_path)
    assert len(FolderNoise(tmp_path, 16000)) == 4  # the csv's files, not every wav in audio/
    dogs = FolderNoise(tmp_path, 16000, categories=["dog", "rain"])
    assert sorted(p.name for p in dogs.files) == ["1-1-A-0.wav", "1-2-A-0.wav", "2-1-A-2.wav"]
    assert dogs.clip(0).shape == (800,)  # 0.05 s at 16 kHz


def test_esc50_unknown_category_suggests_one(tmp_path):
    make_esc50(tmp_path)
    with pytest.raises(NoiseSourceError, match=r"no clips of category 'dgo'\. Did you mean 'dog'\?.*rooster"):
        FolderNoise(tmp_path, 16000, categories=["dgo"])


def test_categories_without_esc50_metadata_are_an_error(tmp_path):
    write_wav(tmp_path / "a.wav", sine(100, 0.01, 8000), 8000)
    with pytest.raises(NoiseSourceError, match=r"need ESC-50's .*esc50\.csv"):
        FolderNoise(tmp_path, 8000, categories=["dog"])


def test_esc50_csv_listing_a_missing_file_names_it(tmp_path):
    make_esc50(tmp_path)
    (tmp_path / "audio" / "1-3-A-1.wav").unlink()
    with pytest.raises(NoiseSourceError, match=r"lists 1 file\(s\) missing from .*audio: 1-3-A-1\.wav"):
        FolderNoise(tmp_path, 16000)


def test_missing_folder_names_the_path(tmp_path):
    missing = tmp_path / "ESC-50-master"
    with pytest.raises(NoiseFolderNotFoundError, match=r"noise folder .*ESC-50-master does not exist") as info:
        FolderNoise(missing, 16000)
    assert isinstance(info.value, FileNotFoundError)  # the CLI reports these without a traceback


def test_folder_without_wavs_is_an_error(tmp_path):
    (tmp_path / "readme.md").write_text("x")
    with pytest.raises(NoiseSourceError, match=r"holds no \.wav files"):
        FolderNoise(tmp_path, 16000)


def riff(fmt_tag: int, bits: int = 16, data: bytes = b"\x00\x00" * 4, with_data: bool = True) -> bytes:
    fmt = struct.pack("<HHIIHH", fmt_tag, 1, 8000, 8000 * bits // 8, bits // 8, bits)
    body = b"WAVE" + b"fmt " + struct.pack("<I", len(fmt)) + fmt
    if with_data:
        body += b"data" + struct.pack("<I", len(data)) + data
    return b"RIFF" + struct.pack("<I", len(body)) + body


def ulaw() -> bytes:
    import io

    import soundfile as sf

    buf = io.BytesIO()
    sf.write(buf, np.full(100, 0.1, np.float32), 8000, format="WAV", subtype="ULAW")
    return buf.getvalue()


@pytest.mark.parametrize(
    "content,match",
    [
        (b"this is not audio at all", r"bad\.wav: not a WAV or FLAC file that can be read \(Format not recognised"),
        (riff(0x0055), r"bad\.wav: not a WAV or FLAC file that can be read \(.*Malformed 'fmt ' chunk"),
        (ulaw(), r"bad\.wav: unsupported sample format ULAW"),
        (riff(0x0001, with_data=False), r"bad\.wav: not a WAV or FLAC file that can be read \(.*No 'data' chunk"),
        (riff(0x0001, data=b""), r"bad\.wav: the file holds no audio samples"),
        (riff(0x0001, data=b"\x00\x01" * 4)[:-3], r"bad\.wav: truncated: its header announces 8 bytes of audio"),
        (b"", r"bad\.wav: the file is empty \(0 bytes\)"),
    ],
)
def test_a_bad_wav_fails_when_the_source_is_built_and_names_the_file(tmp_path, content, match):
    write_wav(tmp_path / "good.wav", sine(100, 0.01, 8000), 8000)
    (tmp_path / "bad.wav").write_bytes(content)
    with pytest.raises(WavFormatError, match=match) as info:
        FolderNoise(tmp_path, 8000)
    assert isinstance(info.value, AudioFileError) and isinstance(info.value, SoundactError)  # one error type


def test_the_lru_cache_respects_its_budget(tmp_path):
    for i in range(4):
        write_wav(tmp_path / f"{i}.wav", sine(100, 0.1, 8000), 8000)  # 800 float32 samples = 3200 bytes each
    src = FolderNoise(tmp_path, 8000, cache_mb=7000 / 2**20)
    for i in range(4):
        src.clip(i)
    assert [Path(k[0]).name for k in src.cache] == ["2.wav", "3.wav"] and src.cache.bytes == 6400
    assert torch.equal(src.clip(0), FolderNoise(tmp_path, 8000, cache_mb=0).clip(0))  # evicted clips reload the same


@pytest.mark.parametrize("normalize", ["rms", "peak", "none"])
def test_changing_a_draw_does_not_change_the_cached_clip(tmp_path, normalize):
    write_wav(tmp_path / "a.wav", sine(100, 0.1, 8000), 8000)
    src = FolderNoise(tmp_path, 8000, normalize=normalize)
    first = src.sample(500, gen(0))
    kept = first.clone()
    first += 1.0
    whole = src.clip(0)
    whole *= 0.0
    assert torch.equal(src.sample(500, gen(0)), kept)


@settings(max_examples=40, deadline=None)
@given(length=st.integers(1, 50), n=st.integers(1, 200), seed=st.integers(0, 2**31 - 1))
def test_crop_or_loop(length, n, seed):
    clip = torch.arange(length, dtype=torch.float64)
    out = crop_or_loop(clip, n, gen(seed))
    assert out.shape == (n,)
    # always a run of consecutive samples of the clip looped end to end
    steps = torch.remainder(out[1:] - out[:-1], length)
    assert (steps == (1 % length)).all()
    if length >= n:
        assert out[-1] - out[0] == n - 1  # a crop never wraps


# -- synthesised sources ----------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", SYNTH_KINDS)
@pytest.mark.parametrize("rate", [16000, 48000])
def test_each_synth_kind_is_finite_at_the_target_level_and_deterministic(kind, rate):
    src = SynthNoise(rate, [kind])
    a = src.sample(rate, gen(1))
    assert a.shape == (rate,) and a.dtype == torch.float32 and torch.isfinite(a).all()
    assert abs(a.pow(2).mean().sqrt().item() - TARGET_RMS) < 1e-4
    assert torch.equal(a, src.sample(rate, gen(1)))
    assert not torch.equal(a, src.sample(rate, gen(2)))


@pytest.mark.parametrize("kind", ["tone", "chords"])
def test_tonal_kinds_keep_every_partial_below_nyquist(kind):
    # at 8 kHz many harmonics would pass Nyquist; they are dropped, not aliased. An aliased partial can
    # land anywhere below Nyquist, but over ten clips some land in the empty top band (0.45-0.5 x rate)
    rate = 8000
    src = SynthNoise(rate, [kind])
    for seed in range(10):
        a = src.sample(rate, gen(seed)).double()
        spec = torch.fft.rfft(a * torch.hann_window(rate, dtype=torch.float64)).abs().pow(2)
        freqs = torch.fft.rfftfreq(rate, 1 / rate)
        assert spec[freqs > 0.46 * rate].sum() < 1e-4 * spec.sum(), seed  # float32 rounding is ~1e-6


@settings(max_examples=25, deadline=None)
@given(kind=st.sampled_from(SYNTH_KINDS), n=st.integers(1, 4000), seed=st.integers(0, 2**31 - 1))
def test_synth_any_length(kind, n, seed):
    out = SynthNoise(16000, [kind]).sample(n, gen(seed))
    assert out.shape == (n,) and torch.isfinite(out).all()


def envelope_modulation_peak_hz(x: torch.Tensor, rate: int) -> float:
    env = torch.nn.functional.avg_pool1d(x.double().abs()[None, None], 160, 160)[0, 0]  # 100 Hz envelope
    env = env - env.mean()
    spec = torch.fft.rfft(env).abs()
    f = torch.fft.rfftfreq(env.numel(), 1 / 100)
    spec[f < 1.0] = 0  # ignore the slowest drifts
    return float(f[spec.argmax()])


def test_synth_kinds_have_their_character():
    rate = 16000
    src = SynthNoise(rate)
    g = gen(0)
    # babble: modulated at a syllable-like rate, energy in the speech band
    babble = [src.synthesise("babble", 4 * rate, g) for _ in range(5)]
    for b in babble:
        assert 1.0 <= envelope_modulation_peak_hz(b, rate) <= 10.0
        spec = torch.fft.rfft(b.double()).abs().pow(2)
        freqs = torch.fft.rfftfreq(b.numel(), 1 / rate)
        assert spec[freqs < 4000].sum() > 0.6 * spec.sum()
    # clicks: impulsive (high kurtosis) where a tone is not
    def kurtosis(x):
        x = x.double() - x.double().mean()
        return float(x.pow(4).mean() / x.pow(2).mean() ** 2)

    assert kurtosis(src.synthesise("clicks", 2 * rate, g)) > 10
    assert kurtosis(src.synthesise("tone", 2 * rate, g)) < 4
    # beeps: on/off, with silent gaps
    beep = src.synthesise("beep", 2 * rate, g)
    assert 0.05 < (beep == 0).double().mean() < 0.95


def test_synth_rejects_unknown_kinds_and_bad_rates():
    with pytest.raises(ValueError, match=r"unknown synthesised noise kind\(s\) \['siren'\]"):
        SynthNoise(16000, ["tone", "siren"])
    with pytest.raises(ValueError, match="at least one"):
        SynthNoise(16000, [])
    with pytest.raises(ValueError, match="at least 1000 Hz"):
        SynthNoise(100)


def test_bank_clips_are_fixed_and_calls_depend_only_on_the_generator():
    a = SynthNoise(16000, ["tone", "clicks"], bank=8, bank_seconds=0.5)
    b = SynthNoise(16000, ["tone", "clicks"], bank=8, bank_seconds=0.5)
    for seed in range(20):  # a's bank warms up; b's stays cold
        a.sample(4000, gen(seed))
    assert torch.equal(a.sample(4000, gen(99)), b.sample(4000, gen(99)))  # history does not matter
    assert len(a._bank) <= 8 and a.bank_clip(3).shape == (8000,)
    assert torch.equal(a.bank_clip(3), b.bank_clip(3))
    # each draw is a crop (or loop) of one bank clip
    out = a.sample(3000, gen(5))
    windows = [c.unfold(0, 3000, 1) for c in a._bank.values()]
    assert any((w == out).all(dim=1).any() for w in windows)


def test_warming_up_fills_the_bank_with_the_clips_first_use_would_make():
    warm = SynthNoise(16000, ["tone", "clicks"], bank=5, bank_seconds=0.25)
    cold = SynthNoise(16000, ["tone", "clicks"], bank=5, bank_seconds=0.25)
    warm.bank_clip(2)
    assert warm.warm_up() == 4 and sorted(warm._bank) == [0, 1, 2, 3, 4]
    assert warm.warm_up() == 0  # nothing left to make
    assert torch.equal(warm.sample(3000, gen(7)), cold.sample(3000, gen(7)))
    assert SynthNoise(16000, ["tone"]).warm_up() == 0  # no bank: every clip is made afresh anyway


def test_a_policy_warms_up_its_audio_augmentations(tmp_path):
    from helpers import tiny_spec
    from soundact.policy import SoundActPolicy

    policy = SoundActPolicy(tiny_spec("ours"))
    sources = [a.noise_source for a in policy.audio_augment if hasattr(a, "noise_source")]
    assert sources and all(isinstance(s, SynthNoise) for s in sources)
    assert policy.warm_up_augmentations() == sum(s.bank for s in sources)
    assert policy.warm_up_augmentations() == 0


def test_sample_batch_is_independent_clips():
    src = SynthNoise(16000, ["tone"])
    batch = src.sample_batch(3, 1000, gen(0))
    assert batch.shape == (3, 1000)
    assert not torch.equal(batch[0], batch[1])
    assert src.sample_batch(0, 1000, gen(0)).shape == (0, 1000)


# -- params -------------------------------------------------------------------------------------------
def test_params_folder_required_for_kind_folder():
    with pytest.raises(ValidationError, match="folder is required when kind is 'folder'"):
        NoiseSourceParams(kind="folder")


def test_params_folder_with_kind_synth_is_a_mistake_not_ignored():
    with pytest.raises(ValidationError, match=r"folder is set \('/data/esc50'\) but kind is 'synth'"):
        NoiseSourceParams(folder="/data/esc50")
    with pytest.raises(ValidationError, match="categories select ESC-50 clips"):
        NoiseSourceParams(categories=["dog"])


def test_params_check_existence_at_build_time_naming_the_path(tmp_path):
    prm = NoiseSourceParams(kind="folder", folder=str(tmp_path / "nowhere"))  # validates: may exist elsewhere
    with pytest.raises(NoiseFolderNotFoundError, match="nowhere does not exist"):
        prm.build(16000)


def test_params_build_both_kinds(tmp_path):
    write_wav(tmp_path / "a.wav", sine(100, 0.01, 8000), 8000)
    synth = NoiseSourceParams(synth_bank=3, synth_bank_seconds=0.25).build(16000)
    assert isinstance(synth, SynthNoise) and synth.bank == 3 and synth.bank_samples == 4000
    src = NoiseSourceParams(kind="folder", folder=str(tmp_path), normalize="peak").build(16000)
    assert isinstance(src, FolderNoise) and src.sample_rate == 16000 and src.normalize == "peak"
    with pytest.raises(ValidationError, match="synth_kinds"):
        NoiseSourceParams(synth_kinds=["hum"])
    with pytest.raises(ValidationError, match="Extra inputs are not permitted"):
        NoiseSourceParams(foldr="x")
