"""read_audio: one integer scaling for every width, channels mixed or kept, one resampler, a byte-bounded cache,
and an AudioFileError naming the file and what is wrong with it."""

from __future__ import annotations

import io
import os
import pickle
import struct
import wave
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
import torch
import torchaudio.functional as AF
from scipy.io import wavfile

from soundact import SoundactError
from soundact.audio import DEFAULT_CACHE, AudioCache, AudioFileError, audio_info, read_audio


def ints(n: int, bits: int, channels: int = 1, seed: int = 0) -> np.ndarray:
    top = 2 ** (bits - 1)
    x = np.random.default_rng(seed).integers(-top, top, size=(n, channels))
    x[0] = -top  # full-scale negative: reads as exactly -1
    x[1] = top - 1
    return x


def write_int24(path: Path, data: np.ndarray, rate: int) -> Path:
    with wave.open(str(path), "wb") as w:
        w.setnchannels(data.shape[1])
        w.setsampwidth(3)
        w.setframerate(rate)
        w.writeframes(b"".join(int(v).to_bytes(4, "little", signed=True)[:3] for v in data.reshape(-1)))
    return path


def sine(freq: float, seconds: float, rate: int, amp: float = 0.5) -> np.ndarray:
    return amp * np.sin(2 * np.pi * freq * np.arange(int(round(seconds * rate))) / rate)


# -- decoding ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("bits,dtype", [(16, np.int16), (32, np.int32)])
def test_integer_pcm_is_divided_by_its_full_scale(tmp_path, bits, dtype):
    x = ints(500, bits, 2)
    wavfile.write(tmp_path / "a.wav", 8000, x.astype(dtype))
    got = read_audio(tmp_path / "a.wav", channels="keep", cache=None)
    assert got.dtype == np.float32 and got.shape == (500, 2)
    np.testing.assert_array_equal(got, (x / 2 ** (bits - 1)).astype(np.float32))
    assert got.min() == -1.0


def test_int24_reads_at_the_same_scale(tmp_path):
    x = ints(300, 24, 1)
    got = read_audio(write_int24(tmp_path / "a.wav", x, 8000), channels="keep", cache=None)
    np.testing.assert_array_equal(got[:, 0], (x[:, 0] / 2**23).astype(np.float32))


def test_uint8_is_centred(tmp_path):
    x = np.random.default_rng(0).integers(0, 256, 200).astype(np.uint8)
    wavfile.write(tmp_path / "a.wav", 8000, x)
    np.testing.assert_array_equal(read_audio(tmp_path / "a.wav", cache=None), ((x.astype(np.float32) - 128) / 128))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_float_wavs_keep_their_values(tmp_path, dtype):
    x = (0.3 * np.random.default_rng(1).standard_normal(400)).astype(dtype)
    wavfile.write(tmp_path / "f.wav", 8000, x)
    np.testing.assert_array_equal(read_audio(tmp_path / "f.wav", cache=None), x.astype(np.float32))


def test_flac_reads_like_the_same_wav(tmp_path):
    x = ints(800, 16, 2)
    wavfile.write(tmp_path / "a.wav", 16000, x.astype(np.int16))
    sf.write(tmp_path / "a.flac", x.astype(np.int16), 16000, subtype="PCM_16")
    np.testing.assert_array_equal(read_audio(tmp_path / "a.flac", cache=None), read_audio(tmp_path / "a.wav", cache=None))
    assert audio_info(tmp_path / "a.flac").format == "FLAC"


def test_stereo_is_averaged_or_kept_as_asked(tmp_path):
    left, right = sine(300, 0.1, 8000, 0.6), sine(700, 0.1, 8000, 0.2)
    wavfile.write(tmp_path / "s.wav", 8000, np.stack([left, right], 1).astype(np.float32))
    kept = read_audio(tmp_path / "s.wav", channels="keep", cache=None)
    mono = read_audio(tmp_path / "s.wav", channels="mono", cache=None)
    assert kept.shape == (800, 2) and mono.shape == (800,)
    np.testing.assert_array_equal(kept[:, 0], left.astype(np.float32))
    np.testing.assert_allclose(mono, (left + right) / 2, atol=1e-7)
    wavfile.write(tmp_path / "m.wav", 8000, left.astype(np.float32))
    assert read_audio(tmp_path / "m.wav", channels="keep", cache=None).shape == (800, 1)


def peak_hz(x: np.ndarray, rate: int) -> float:
    spec = np.abs(np.fft.rfft(x * np.hanning(len(x))))
    return float(np.fft.rfftfreq(len(x), 1 / rate)[np.argmax(spec)])


def test_resampling_44k1_to_16k_keeps_a_sines_frequency_and_duration(tmp_path):
    x = sine(1000.0, 1.0, 44100).astype(np.float32)
    wavfile.write(tmp_path / "s.wav", 44100, x)
    y = read_audio(tmp_path / "s.wav", 16000, cache=None)
    assert y.shape == (16000,)  # one second
    assert abs(peak_hz(y, 16000) - 1000.0) <= 1.0  # bins are 1 Hz; read as if 16 kHz it would be 363 Hz
    assert abs(np.sqrt(np.mean(y[1000:-1000] ** 2)) - 0.5 / np.sqrt(2)) < 0.01  # level kept
    # the one resampler: exactly torchaudio's, as the data pipeline uses
    np.testing.assert_array_equal(y, AF.resample(torch.from_numpy(x), 44100, 16000).numpy())


def test_kept_channels_are_resampled_each_on_its_own(tmp_path):
    st = np.stack([sine(500, 0.2, 44100), sine(2000, 0.2, 44100, 0.1)], 1).astype(np.float32)
    wavfile.write(tmp_path / "st.wav", 44100, st)
    y = read_audio(tmp_path / "st.wav", 16000, channels="keep", cache=None)
    assert y.shape == (3200, 2)
    for c in range(2):
        np.testing.assert_allclose(y[:, c], AF.resample(torch.from_numpy(st[:, c].copy()), 44100, 16000).numpy(), atol=1e-6)


# -- the cache ----------------------------------------------------------------------------------------
def test_a_second_read_is_a_cache_hit_and_an_edited_file_is_read_again(tmp_path):
    cache = AudioCache(10 * 2**20)
    path = tmp_path / "a.wav"
    wavfile.write(path, 8000, np.full(100, 1000, np.int16))
    a = read_audio(path, 16000, cache=cache)
    b = read_audio(path, 16000, cache=cache)
    assert b is a and (cache.hits, cache.misses) == (1, 1)
    assert not a.flags.writeable  # nobody can change what the next caller gets
    with pytest.raises(ValueError):
        a[0] = 0
    assert read_audio(path, 8000, cache=cache) is not a and cache.misses == 2  # another rate is another entry
    wavfile.write(path, 8000, np.full(120, 2000, np.int16))
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # a later modification time, whatever the clock
    c = read_audio(path, 8000, cache=cache)
    assert c.shape == (120,) and c[0] == 2000 / 32768


def test_the_cache_is_bounded_in_bytes_least_recently_used_first(tmp_path):
    cache = AudioCache(9000)  # room for two 4000-byte clips
    paths = []
    for i in range(3):
        paths.append(tmp_path / f"{i}.wav")
        wavfile.write(paths[-1], 8000, np.full(1000, 100 * (i + 1), np.int16))  # 1000 float32 = 4000 bytes
    read_audio(paths[0], cache=cache)
    read_audio(paths[1], cache=cache)
    read_audio(paths[0], cache=cache)  # 0 is now the most recent
    read_audio(paths[2], cache=cache)  # evicts 1
    assert [Path(k[0]).name for k in cache] == ["0.wav", "2.wav"] and cache.bytes == 8000
    small = AudioCache(100)
    read_audio(paths[0], cache=small)
    assert len(small) == 0 and small.bytes == 0  # larger than the whole budget: not kept
    assert DEFAULT_CACHE.max_bytes == 256 * 2**20


def test_no_cache_reads_every_time(tmp_path):
    wavfile.write(tmp_path / "a.wav", 8000, np.ones(10, np.float32))
    assert read_audio(tmp_path / "a.wav", cache=None) is not read_audio(tmp_path / "a.wav", cache=None)


# -- errors ---------------------------------------------------------------------------------------------
def riff(fmt_tag: int = 1, bits: int = 16, data: bytes = b"\x00\x01" * 4, with_data: bool = True, claim: int | None = None) -> bytes:
    fmt = struct.pack("<HHIIHH", fmt_tag, 1, 8000, 8000 * max(bits // 8, 1), max(bits // 8, 1), bits)
    body = b"WAVE" + b"fmt " + struct.pack("<I", len(fmt)) + fmt
    if with_data:
        body += b"data" + struct.pack("<I", len(data) if claim is None else claim) + data
    return b"RIFF" + struct.pack("<I", len(body)) + body


def nan_wav() -> bytes:
    buf = io.BytesIO()
    wavfile.write(buf, 8000, np.array([0.1, np.nan, 0.2, np.inf], np.float32))
    return buf.getvalue()


def cut_wav() -> bytes:
    """A good 16-bit WAV of 1000 frames with the second half of its data cut off (a copy that stopped)."""
    buf = io.BytesIO()
    wavfile.write(buf, 8000, np.full(1000, 1000, np.int16))
    return buf.getvalue()[: 44 + 1000]


def ulaw_wav() -> bytes:
    buf = io.BytesIO()
    sf.write(buf, np.full(100, 0.1, np.float32), 8000, format="WAV", subtype="ULAW")
    return buf.getvalue()


BAD = {
    "empty": (b"", r"the file is empty \(0 bytes\)"),
    "text": (b"this is not audio at all, just some text", r"not a WAV or FLAC file that can be read"),
    "riff_junk": (b"RIFF....WAVEjunk", r"not a WAV or FLAC file that can be read"),
    "mp3_in_wav": (riff(0x0055), r"(unsupported sample format|not a WAV or FLAC file)"),
    "ulaw": (ulaw_wav(), r"unsupported sample format ULAW \(U-Law\); expected integer PCM"),
    "no_data_chunk": (riff(with_data=False), r"(no audio samples|not a WAV or FLAC file)"),
    "no_samples": (riff(data=b""), r"no audio samples"),
    "truncated": (riff(data=b"\x00\x01" * 4, claim=4000), r"truncated: its header announces 4000 bytes of audio, the file holds 8"),
    "cut": (cut_wav(), r"truncated: its header announces 2000 bytes of audio, the file holds 1000"),
    "nan": (nan_wav(), r"contains 2 NaN or infinite sample\(s\), the first at frame 1, channel 0"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_each_bad_file_is_an_audio_file_error_naming_it(tmp_path, case):
    content, match = BAD[case]
    path = tmp_path / f"{case}.wav"
    path.write_bytes(content)
    with pytest.raises(AudioFileError, match=match) as info:
        read_audio(path, 16000, cache=None)
    err = info.value
    assert str(err).startswith(f"{path}: ") and err.path == path
    assert isinstance(err, SoundactError) and isinstance(err, ValueError)
    assert str(pickle.loads(pickle.dumps(err))) == str(err)  # crosses DataLoader worker processes intact


def test_other_containers_and_missing_files_are_refused(tmp_path):
    sf.write(tmp_path / "a.aiff", np.zeros(100, np.float32) + 0.1, 8000, format="AIFF", subtype="PCM_16")
    with pytest.raises(AudioFileError, match=r"a\.aiff: the file is AIFF.*expected WAV or FLAC"):
        read_audio(tmp_path / "a.aiff")
    with pytest.raises(AudioFileError, match=r"nowhere\.wav: no such file"):
        read_audio(tmp_path / "nowhere.wav")
    with pytest.raises(AudioFileError, match=r"is not a file"):
        read_audio(tmp_path)


def test_bad_arguments_are_refused(tmp_path):
    wavfile.write(tmp_path / "a.wav", 8000, np.ones(10, np.float32))
    with pytest.raises(ValueError, match="channels must be 'mono' or 'keep', got 'left'"):
        read_audio(tmp_path / "a.wav", channels="left")  # type: ignore[arg-type]
    for bad in (0, -8000, 1.5, True):
        with pytest.raises(ValueError, match="rate must be a positive whole number"):
            read_audio(tmp_path / "a.wav", bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="max_bytes must be >= 0"):
        AudioCache(-1)
