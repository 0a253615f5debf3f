"""Where distractor noise clips come from: a folder of WAV files, or synthesised locally.

A :class:`NoiseSource` returns mono clips at the sample rate it was built for, of any requested length.
Both kinds are deterministic under a ``torch.Generator`` (a CPU one: clips are read or made on the CPU).

- :class:`FolderNoise`: ESC-50's layout (``audio/*.wav`` with ``meta/esc50.csv``) or any folder searched
  recursively for ``.wav`` files. Files at another rate are resampled (ManiWAV mixed 44.1 kHz clips into
  48 kHz audio as if they were 48 kHz, which shifts every frequency by 9 %), multichannel files are
  averaged to mono, and a clip is randomly cropped, or looped when it is shorter than the request.
- :class:`SynthNoise`: tones, beeps, babble, keyboard clicks and music-like chords, all made here so
  the library needs no download.

:class:`NoiseSourceParams` is the pydantic model the audio augmentations embed as their ``noise`` field.
"""

from __future__ import annotations

import csv
import difflib
import math
import struct
import warnings
from abc import ABC, abstractmethod
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Sequence

import numpy as np
import torch
from pydantic import Field, model_validator

from ..errors import SoundactError
from ..specs import StrictModel

#: every clip a source returns is scaled to this RMS (-20 dBFS) unless told otherwise, so that a gain
#: of 1 means the same loudness whatever the source
TARGET_RMS = 0.1

SynthKind = Literal["tone", "beep", "babble", "clicks", "chords"]
SYNTH_KINDS: tuple[str, ...] = ("tone", "beep", "babble", "clicks", "chords")


class NoiseSourceError(SoundactError, ValueError):
    """A noise source that cannot be built or read."""


class NoiseFolderNotFoundError(NoiseSourceError, FileNotFoundError):
    """The noise folder does not exist."""


class WavFormatError(NoiseSourceError):
    """A file that is not a WAV file this library can read; the message names the file."""


# -- WAV files -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class WavInfo:
    path: Path
    sample_rate: int
    channels: int
    bits: int
    format: Literal["pcm", "float"]
    frames: int


_WAVE_FORMAT_PCM = 0x0001
_WAVE_FORMAT_FLOAT = 0x0003
_WAVE_FORMAT_EXTENSIBLE = 0xFFFE


def wav_info(path: str | Path) -> WavInfo:
    """Read a WAV file's header only (cheap), so a bad file fails when a source is built, not mid-training."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            head = f.read(12)
            if len(head) < 12 or head[:4] not in (b"RIFF", b"RF64") or head[8:12] != b"WAVE":
                raise WavFormatError(f"{path}: not a WAV file (expected a RIFF/WAVE header, got {head[:12]!r})")
            if head[:4] == b"RF64":
                raise WavFormatError(f"{path}: RF64 (over-4-GiB) WAV files are not supported")
            fmt = None
            while True:
                chunk = f.read(8)
                if len(chunk) < 8:
                    break
                cid, size = chunk[:4], struct.unpack("<I", chunk[4:])[0]
                if cid == b"fmt ":
                    body = f.read(size)
                    if len(body) < 16:
                        raise WavFormatError(f"{path}: truncated 'fmt ' chunk ({len(body)} bytes, expected >= 16)")
                    tag, channels, rate, _, block_align, bits = struct.unpack("<HHIIHH", body[:16])
                    if tag == _WAVE_FORMAT_EXTENSIBLE and len(body) >= 26:
                        tag = struct.unpack("<H", body[24:26])[0]  # first two bytes of the sub-format GUID
                    fmt = (tag, channels, rate, block_align, bits)
                    if size % 2:
                        f.read(1)
                elif cid == b"data":
                    if fmt is None:
                        raise WavFormatError(f"{path}: 'data' chunk before the 'fmt ' chunk")
                    tag, channels, rate, block_align, bits = fmt
                    kind = {_WAVE_FORMAT_PCM: "pcm", _WAVE_FORMAT_FLOAT: "float"}.get(tag)
                    if kind is None:
                        raise WavFormatError(
                            f"{path}: unsupported WAV encoding (format tag 0x{tag:04x}); "
                            "expected integer PCM (0x0001) or IEEE float (0x0003)"
                        )
                    ok_bits = (8, 16, 24, 32) if kind == "pcm" else (32, 64)
                    if bits not in ok_bits:
                        raise WavFormatError(f"{path}: {bits}-bit {kind} WAV is not supported; expected one of {ok_bits}")
                    if channels < 1 or rate < 1 or block_align < 1:
                        raise WavFormatError(f"{path}: invalid header (channels={channels}, rate={rate})")
                    frames = size // block_align
                    if frames == 0:
                        raise WavFormatError(f"{path}: the WAV file holds no audio samples")
                    return WavInfo(path, rate, channels, bits, kind, frames)  # type: ignore[arg-type]
                else:
                    f.seek(size + (size % 2), 1)  # chunks are padded to an even size
    except OSError as exc:
        raise WavFormatError(f"{path}: cannot read the file ({exc.strerror or exc})") from None
    raise WavFormatError(f"{path}: no {'data' if fmt else 'fmt '} chunk found; the file is truncated or not a WAV file")


def read_wav(path: str | Path) -> tuple[np.ndarray, int]:
    """A WAV file as float32 ``[frames, channels]`` in [-1, 1] and its sample rate."""
    from scipy.io import wavfile

    path = Path(path)
    wav_info(path)  # a clear message for the common failures before scipy's terser ones
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", wavfile.WavFileWarning)  # unknown chunks (LIST, cue) are harmless
            rate, data = wavfile.read(path)
    except (ValueError, OSError, EOFError) as exc:
        raise WavFormatError(f"{path}: cannot decode the WAV data ({exc})") from None
    if data.ndim == 1:
        data = data[:, None]
    if data.dtype == np.uint8:
        out = (data.astype(np.float32) - 128.0) / 128.0
    elif np.issubdtype(data.dtype, np.integer):
        # scipy returns 24-bit samples left-justified in int32, so full scale is the dtype's
        out = data.astype(np.float32) / float(-np.iinfo(data.dtype).min)
    else:
        out = data.astype(np.float32)
    if not np.isfinite(out).all():
        raise WavFormatError(f"{path}: the file contains NaN or infinite samples")
    return out, int(rate)


# -- sources -------------------------------------------------------------------------------------
def _check_generator(generator: torch.Generator | None) -> None:
    if generator is not None and generator.device.type != "cpu":
        raise ValueError(f"noise clips are drawn on the CPU: pass a CPU torch.Generator (got one on {generator.device})")


def _randint(high: int, generator: torch.Generator | None) -> int:
    return int(torch.randint(high, (1,), generator=generator).item())


def _uniform(lo: float, hi: float, generator: torch.Generator | None) -> float:
    return lo + (hi - lo) * float(torch.rand((), generator=generator, dtype=torch.float64))


def _log_uniform(lo: float, hi: float, generator: torch.Generator | None) -> float:
    return math.exp(_uniform(math.log(lo), math.log(hi), generator))


def _scale_to_rms(x: torch.Tensor, rms: float = TARGET_RMS) -> torch.Tensor:
    current = x.pow(2).mean().sqrt()
    return x * (rms / current) if current > 1e-8 else x  # a silent clip stays silent


def crop_or_loop(clip: torch.Tensor, num_samples: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """``num_samples`` of a 1-D clip from a random start; a short clip is repeated end to end."""
    n = clip.shape[-1]
    if n == 0:
        raise ValueError("cannot take samples from an empty clip")
    if n >= num_samples:
        start = _randint(n - num_samples + 1, generator)
        return clip[start : start + num_samples]
    start = _randint(n, generator)  # a random phase of the loop, so the seam is not always at 0
    reps = (start + num_samples + n - 1) // n
    return clip.repeat(reps)[start : start + num_samples]


class NoiseSource(ABC):
    """Mono clips at ``sample_rate``."""

    sample_rate: int

    @abstractmethod
    def sample(self, num_samples: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """One clip: a float32 CPU tensor ``[num_samples]``."""

    def sample_batch(self, batch: int, num_samples: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``batch`` independent clips ``[batch, num_samples]``."""
        _check_generator(generator)
        if batch == 0:
            return torch.zeros(0, num_samples)
        return torch.stack([self.sample(num_samples, generator) for _ in range(batch)])


class FolderNoise(NoiseSource):
    """Clips from a folder of WAV files, at ``sample_rate``.

    ESC-50's layout (``audio/`` and ``meta/esc50.csv``) is recognised: the csv lists the clips and
    ``categories`` picks some of its classes. Any other folder is searched recursively for ``*.wav``.
    Every file's header is checked when the source is built. Decoded, resampled clips are kept in a
    least-recently-used cache of ``cache_mb`` megabytes.
    """

    def __init__(
        self,
        path: str | Path,
        sample_rate: int,
        *,
        categories: Sequence[str] | None = None,
        normalize: Literal["rms", "peak", "none"] = "rms",
        cache_mb: float = 256.0,
    ):
        if sample_rate < 1:
            raise ValueError(f"sample_rate must be a positive number of Hz, got {sample_rate}")
        if normalize not in ("rms", "peak", "none"):
            raise ValueError(f"normalize must be 'rms', 'peak' or 'none', got {normalize!r}")
        self.root = Path(path).expanduser()
        self.sample_rate = int(sample_rate)
        self.normalize = normalize
        self.cache_bytes = int(cache_mb * 2**20)
        if not self.root.exists():
            raise NoiseFolderNotFoundError(f"noise folder {self.root} does not exist (resolved: {self.root.resolve()})")
        if not self.root.is_dir():
            raise NoiseSourceError(f"noise folder {self.root} is not a folder")
        self.files = self._discover(categories)
        self.infos = [wav_info(f) for f in self.files]
        self._cache: OrderedDict[int, torch.Tensor] = OrderedDict()
        self._cached_bytes = 0

    def _discover(self, categories: Sequence[str] | None) -> list[Path]:
        meta = self.root / "meta" / "esc50.csv"
        audio = self.root / "audio"
        if meta.is_file() and audio.is_dir():
            with meta.open(newline="", encoding="utf-8") as f:
                rows = list(csv.DictReader(f))
            if rows and "filename" not in rows[0]:
                raise NoiseSourceError(f"{meta}: expected a 'filename' column, got columns {list(rows[0])}")
            if categories:
                known = sorted({r.get("category", "") for r in rows})
                for c in categories:
                    if c not in known:
                        close = difflib.get_close_matches(c, known, n=1)
                        hint = f" Did you mean {close[0]!r}?" if close else ""
                        raise NoiseSourceError(f"{meta}: no clips of category {c!r}.{hint} Categories: {', '.join(known)}")
                rows = [r for r in rows if r.get("category") in set(categories)]
            files = [audio / r["filename"] for r in rows]
            missing = [f.name for f in files if not f.is_file()]
            if missing:
                shown = ", ".join(missing[:5]) + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
                raise NoiseSourceError(f"{meta} lists {len(missing)} file(s) missing from {audio}: {shown}")
        else:
            if categories:
                raise NoiseSourceError(
                    f"categories {list(categories)} need ESC-50's {self.root / 'meta' / 'esc50.csv'} and "
                    f"{self.root / 'audio'}/, which {self.root} does not have"
                )
            files = sorted(p for p in self.root.rglob("*") if p.suffix.lower() == ".wav" and p.is_file())
        if not files:
            raise NoiseSourceError(f"noise folder {self.root} holds no .wav files (searched recursively)")
        return files

    def __len__(self) -> int:
        return len(self.files)

    def clip(self, index: int) -> torch.Tensor:
        """The whole of file ``index``: mono float32 at ``self.sample_rate``, normalised."""
        if index in self._cache:
            self._cache.move_to_end(index)
            return self._cache[index]
        data, rate = read_wav(self.files[index])
        clip = torch.from_numpy(data).mean(dim=1)  # mono downmix: a distractor has no position of its own yet
        if rate != self.sample_rate:
            import torchaudio.functional as AF

            clip = AF.resample(clip, rate, self.sample_rate)
        if self.normalize == "rms":
            clip = _scale_to_rms(clip)
        elif self.normalize == "peak":
            peak = clip.abs().max()
            clip = clip / peak if peak > 0 else clip
        clip = clip.contiguous()
        self._store(index, clip)
        return clip

    def _store(self, index: int, clip: torch.Tensor) -> None:
        size = clip.numel() * clip.element_size()
        if size > self.cache_bytes:
            return
        self._cache[index] = clip
        self._cached_bytes += size
        while self._cached_bytes > self.cache_bytes:
            _, old = self._cache.popitem(last=False)
            self._cached_bytes -= old.numel() * old.element_size()

    def sample(self, num_samples: int, generator: torch.Generator | None = None) -> torch.Tensor:
        _check_generator(generator)
        return crop_or_loop(self.clip(_randint(len(self.files), generator)), num_samples, generator)

    def __repr__(self) -> str:
        return f"FolderNoise({str(self.root)!r}, sample_rate={self.sample_rate}, files={len(self.files)})"


# -- synthesis -----------------------------------------------------------------------------------
def _nyquist_cap(sr: int, hz: float) -> float:
    return min(hz, 0.45 * sr)  # keep every partial below Nyquist: no aliasing


def _raised_cosine_gate(t: torch.Tensor, on: torch.Tensor, ramp: float) -> torch.Tensor:
    """1 inside [0, on], 0 outside, with ``ramp``-second cosine edges (no clicks at the edges)."""
    edge = torch.minimum(t, on - t).clamp(min=0.0) / ramp
    return torch.where(t < on, 0.5 - 0.5 * torch.cos(math.pi * edge.clamp(max=1.0)), torch.zeros_like(t))


def _synth_tone(n: int, sr: int, g: torch.Generator | None) -> torch.Tensor:
    """A steady tone with a few harmonics, slight vibrato and slow level drift (a hum, a whistle, a fan)."""
    t = torch.arange(n, dtype=torch.float64) / sr
    f0 = _log_uniform(120.0, _nyquist_cap(sr, 3000.0), g)
    vib = 1.0 + _uniform(0.0, 0.01, g) * torch.sin(2 * math.pi * _uniform(3.0, 6.0, g) * t)
    phase = 2 * math.pi * torch.cumsum(f0 * vib, 0) / sr + _uniform(0, 2 * math.pi, g)
    out = torch.zeros(n, dtype=torch.float64)
    for k in range(1, 1 + 1 + _randint(4, g)):
        if k * f0 < 0.45 * sr:
            out += torch.sin(k * phase) / k
    drift = 1.0 + 0.3 * torch.sin(2 * math.pi * _uniform(0.1, 0.5, g) * t + _uniform(0, 2 * math.pi, g))
    return out * drift


def _synth_beep(n: int, sr: int, g: torch.Generator | None) -> torch.Tensor:
    """Groups of 1-4 tone bursts with a pause between groups: an alarm clock, a microwave, a reversing truck."""
    t = torch.arange(n, dtype=torch.float64) / sr
    f = _log_uniform(600.0, _nyquist_cap(sr, 4000.0), g)
    on, off = _uniform(0.04, 0.25, g), _uniform(0.04, 0.3, g)
    per_group, pause = 1 + _randint(4, g), _uniform(0.0, 0.6, g)
    period = per_group * (on + off) + pause
    p = torch.remainder(t + _uniform(0.0, period, g), period)
    idx = torch.floor(p / (on + off))
    within = p - idx * (on + off)
    gate = _raised_cosine_gate(within, torch.full_like(within, on), 0.005) * (idx < per_group)
    carrier = torch.sin(2 * math.pi * f * t)
    if _uniform(0, 1, g) < 0.5:  # many alarms are two-tone
        carrier = carrier + 0.5 * torch.sin(2 * math.pi * _nyquist_cap(sr, f * _uniform(1.2, 1.6, g)) * t)
    return carrier * gate


def _gaussian_bands(freqs: torch.Tensor, centres: torch.Tensor, widths: torch.Tensor) -> torch.Tensor:
    """Sum of Gaussian resonances: ``centres``/``widths`` [frames, k] -> gains [frames, bins]; each weaker than the last."""
    weights = 0.5 ** torch.arange(centres.shape[1], dtype=torch.float64)
    z = (freqs[None, None, :] - centres[:, :, None]) / widths[:, :, None]
    return (weights[None, :, None] * torch.exp(-0.5 * z**2)).sum(dim=1)


def _one_talker(n: int, sr: int, g: torch.Generator | None) -> torch.Tensor:
    """One voice: syllables of 0.12-0.3 s (3-8 a second), each voiced (a glottal pulse train through three
    formants) or unvoiced (noise through one high band), under a sin^2 envelope; some are pauses.

    Vectorised over syllables: the excitation is made for the whole clip and filtered in one STFT whose
    per-frame gains follow the syllable at the frame's centre.
    """
    k = int(n / (0.12 * sr)) + 3  # enough syllables to cover the clip at the fastest rate
    u = lambda lo, hi, size=k: lo + (hi - lo) * torch.rand(size, generator=g, dtype=torch.float64)  # noqa: E731
    dur = u(0.12, 0.30)
    starts = torch.cumsum(dur, 0) - dur - u(0.0, 0.3, 1)  # start mid-syllable
    voiced = torch.rand(k, generator=g) < 0.8
    pause = torch.rand(k, generator=g) < 0.12
    glide = u(-0.15, 0.15)
    f0 = float(u(90.0, 250.0, 1))
    formants = torch.stack(
        [u(300, 850), u(850, _nyquist_cap(sr, 2400)), u(_nyquist_cap(sr, 2400), _nyquist_cap(sr, 3400))], 1
    )
    hiss = u(_nyquist_cap(sr, 2500), _nyquist_cap(sr, 6000))[:, None]

    t = torch.arange(n, dtype=torch.float64) / sr
    syl = (torch.searchsorted(starts, t, right=True) - 1).clamp(0, k - 1)
    frac = ((t - starts[syl]) / dur[syl]).clamp(0.0, 1.0)
    pitch = f0 * (1.0 + glide[syl] * frac)
    cycles = torch.cumsum(pitch, 0) / sr
    pulses = torch.diff(torch.floor(cycles), prepend=torch.floor(cycles[:1])) * (sr / f0) ** 0.5  # ~unit power
    # float32 draws are several times cheaper than float64 ones; the precision is irrelevant for noise
    noise = torch.randn(n, generator=g).double()
    excitation = torch.where(voiced[syl], pulses + 0.05 * noise, noise)

    n_fft = 512 if sr >= 8000 else 128
    hop = n_fft // 4
    window = torch.hann_window(n_fft, dtype=torch.float64)
    freqs = torch.fft.rfftfreq(n_fft, 1.0 / sr).to(torch.float64)
    pad = max(0, n_fft - n)
    spec = torch.stft(torch.nn.functional.pad(excitation, (0, pad)), n_fft, hop, window=window, return_complex=True)
    frame_syl = syl[(torch.arange(spec.shape[1]) * hop).clamp(max=n - 1)]
    widths = torch.tensor([80.0, 120.0, 180.0], dtype=torch.float64).expand(k, 3)
    vowel = _gaussian_bands(freqs, formants, widths)
    fricative = 0.3 * _gaussian_bands(freqs, hiss, torch.full_like(hiss, 900.0))
    # one filter per frame, from the syllable at its centre; syllable edges are silent (the
    # envelope below), so switching filters between frames makes no audible step
    gains = torch.where(voiced[:, None], vowel, fricative)[frame_syl]
    out = torch.istft(spec * gains.T, n_fft, hop, window=window, length=n + pad)[:n]
    envelope = torch.sin(math.pi * frac) ** 2 * (~pause[syl])
    return out * envelope


def _synth_babble(n: int, sr: int, g: torch.Generator | None) -> torch.Tensor:
    """Speech-like sound: formant-filtered pulse trains and noise, modulated at the syllable rate.

    One talker is a conversation; two to four at once are babble.
    """
    talkers = 1 + _randint(4, g)
    out = torch.zeros(n, dtype=torch.float64)
    for _ in range(talkers):
        out += _scale_to_rms(_one_talker(n, sr, g), 1.0) * _uniform(0.5, 1.0, g)
    return out


def _synth_clicks(n: int, sr: int, g: torch.Generator | None) -> torch.Tensor:
    """Keyboard typing: short decaying noise bursts plus a key resonance, key-down and key-up."""
    out = torch.zeros(n, dtype=torch.float64)
    rate = _uniform(4.0, 12.0, g)  # keys a second
    resonance = _uniform(_nyquist_cap(sr, 1500.0), _nyquist_cap(sr, 5000.0), g)
    pos = -_exp_interval(rate, sr, g)
    while pos < n:
        for release, amp in ((False, _uniform(0.4, 1.0, g)), (True, _uniform(0.1, 0.4, g))):
            at = pos + (int(_uniform(0.04, 0.1, g) * sr) if release else 0)
            length = max(4, int(_uniform(0.003, 0.012, g) * sr))
            tt = torch.arange(length, dtype=torch.float64) / sr
            decay = torch.exp(-tt / _uniform(0.0005, 0.002, g))
            burst = torch.randn(length, generator=g, dtype=torch.float64) + torch.sin(2 * math.pi * resonance * tt)
            lo, hi = max(at, 0), min(at + length, n)
            if hi > lo:
                out[lo:hi] += amp * (burst * decay)[lo - at : hi - at]
        pos += _exp_interval(rate, sr, g) + (int(_uniform(0.3, 1.0, g) * sr) if _uniform(0, 1, g) < 0.08 else 0)
    return out


def _exp_interval(rate: float, sr: int, g: torch.Generator | None) -> int:
    # Poisson key presses, never closer than 30 ms (nobody types faster)
    u = max(1e-12, 1.0 - _uniform(0, 1, g))
    return int((0.03 + (-math.log(u)) / rate) * sr)


_CHORDS = ((0, 4, 7), (0, 3, 7), (0, 4, 7, 10), (0, 3, 7, 10), (0, 4, 7, 11))
_PROGRESSION_DEGREES = (0, 2, 4, 5, 7, 9)  # roots from the major scale


def _synth_chords(n: int, sr: int, g: torch.Generator | None) -> torch.Tensor:
    """Music-like sound: a progression of chords of plucked harmonic notes over a bass note."""
    out = torch.zeros(n, dtype=torch.float64)
    key = 45 + _randint(15, g)  # MIDI A2..B3
    pos = -_randint(int(0.5 * sr), g)
    while pos < n:
        dur = _uniform(0.3, 1.0, g)
        length = int((dur + 0.08) * sr)
        tt = torch.arange(length, dtype=torch.float64) / sr
        root = key + _PROGRESSION_DEGREES[_randint(len(_PROGRESSION_DEGREES), g)]
        notes = [root - 12] + [root + 12 + i for i in _CHORDS[_randint(len(_CHORDS), g)]]
        env = (tt / 0.01).clamp(max=1.0) * torch.exp(-tt / _uniform(0.3, 1.0, g))  # 10 ms attack, then decay
        env = env * (1.0 - ((tt - dur) / 0.08).clamp(0.0, 1.0))  # 80 ms release into the next chord
        f = 440.0 * 2 ** ((torch.tensor(notes, dtype=torch.float64) - 69) / 12)
        ph = 2 * math.pi * torch.rand(len(notes), generator=g, dtype=torch.float64)
        k = torch.arange(1, 7, dtype=torch.float64)
        partials = (f[:, None] * k[None, :]).flatten()  # [notes * 6]
        amps = ((1.0 / k**1.5)[None, :] * torch.ones(len(notes), 1, dtype=torch.float64)).flatten()
        amps = amps * (partials < 0.45 * sr)  # nothing at or above Nyquist
        phases = (ph[:, None] * k[None, :]).flatten()
        # float32 is plenty for a distractor's phase and several times faster than float64 here
        arg = (2 * math.pi * partials.float())[:, None] * tt.float()[None, :] + phases.float()[:, None]
        seg = (amps.float()[:, None] * torch.sin(arg)).sum(0).double()
        seg = seg * env
        lo, hi = max(pos, 0), min(pos + length, n)
        if hi > lo:
            out[lo:hi] += seg[lo - pos : hi - pos]
        pos += int(dur * sr)
    return out


_SYNTHS = {
    "tone": _synth_tone,
    "beep": _synth_beep,
    "babble": _synth_babble,
    "clicks": _synth_clicks,
    "chords": _synth_chords,
}


class SynthNoise(NoiseSource):
    """Distractors made here: ``kinds`` is drawn from uniformly (repeat a kind to draw it more often).

    Every synthesised clip is scaled to RMS :data:`TARGET_RMS`; frequencies stay below 0.45 x
    ``sample_rate``. With ``bank == 0`` every request is synthesised afresh (a few ms a clip, ~15 ms for
    babble). With ``bank > 0`` clips come from a bank of ``bank`` clips of ``bank_seconds``, clip ``i``
    always the same (made from seed ``i`` on first use and kept), cropped or looped to the request at
    random, like a folder of recordings: after warm-up a batch costs almost nothing. Either way a call's
    output depends only on the generator's state.
    """

    def __init__(self, sample_rate: int, kinds: Sequence[str] = SYNTH_KINDS, *, bank: int = 0, bank_seconds: float = 4.0):
        if sample_rate < 1000:
            raise ValueError(f"sample_rate must be at least 1000 Hz for synthesised noise, got {sample_rate}")
        kinds = list(kinds)
        if not kinds:
            raise ValueError(f"kinds must name at least one of {', '.join(SYNTH_KINDS)}")
        unknown = [k for k in kinds if k not in _SYNTHS]
        if unknown:
            raise ValueError(f"unknown synthesised noise kind(s) {unknown}; expected some of {', '.join(SYNTH_KINDS)}")
        if bank < 0 or not bank_seconds > 0:
            raise ValueError(f"bank must be >= 0 and bank_seconds > 0, got {bank} and {bank_seconds}")
        self.sample_rate = int(sample_rate)
        self.kinds = kinds
        self.bank = int(bank)
        self.bank_samples = max(1, int(round(bank_seconds * sample_rate)))
        self._bank: dict[int, torch.Tensor] = {}

    def synthesise(self, kind: str, num_samples: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """One clip of a given kind, float32 ``[num_samples]``."""
        _check_generator(generator)
        if kind not in _SYNTHS:
            raise ValueError(f"unknown synthesised noise kind {kind!r}; expected one of {', '.join(SYNTH_KINDS)}")
        if num_samples == 0:
            return torch.zeros(0)
        return _scale_to_rms(_SYNTHS[kind](num_samples, self.sample_rate, generator)).float()

    def bank_clip(self, index: int) -> torch.Tensor:
        """Clip ``index`` of the bank: kind ``kinds[index % len(kinds)]``, made from seed ``index``."""
        if index not in self._bank:
            kind = self.kinds[index % len(self.kinds)]
            self._bank[index] = self.synthesise(kind, self.bank_samples, torch.Generator().manual_seed(index))
        return self._bank[index]

    def sample(self, num_samples: int, generator: torch.Generator | None = None) -> torch.Tensor:
        if self.bank:
            return crop_or_loop(self.bank_clip(_randint(self.bank, generator)), num_samples, generator)
        return self.synthesise(self.kinds[_randint(len(self.kinds), generator)], num_samples, generator)

    def __repr__(self) -> str:
        return f"SynthNoise(sample_rate={self.sample_rate}, kinds={self.kinds}, bank={self.bank})"


# -- params ----------------------------------------------------------------------------------------
class NoiseSourceParams(StrictModel):
    """Which noise clips an audio augmentation mixes in."""

    kind: Literal["synth", "folder"] = Field(
        "synth", description="'synth': clips synthesised locally (no download); 'folder': WAV files from `folder`"
    )
    folder: str | None = Field(
        None,
        description="folder of .wav files: ESC-50's layout (audio/*.wav + meta/esc50.csv) or any folder, searched "
        "recursively; required when kind is 'folder'. Checked when the augmentation is built",
    )
    categories: list[str] | None = Field(
        None, description="ESC-50 categories to draw from (needs meta/esc50.csv); every clip when unset"
    )
    synth_kinds: list[SynthKind] = Field(
        default_factory=lambda: list(SYNTH_KINDS),
        min_length=1,
        description="kinds of synthesised clip, drawn uniformly (repeat one to weight it): "
        "tone, beep, babble (speech-like), clicks (keyboard typing), chords (music-like)",
    )
    synth_bank: int = Field(
        256,
        ge=0,
        description="synthesised clips kept and reused (clip i always the same, made on first use), cropped at "
        "random like recordings; 0 synthesises every clip afresh (slower: a few ms each)",
    )
    synth_bank_seconds: float = Field(4.0, gt=0, description="length of each bank clip, seconds")
    normalize: Literal["rms", "peak", "none"] = Field(
        "rms",
        description="level of each folder clip before the gain/SNR: 'rms' scales it to RMS 0.1 (-20 dBFS), 'peak' "
        "to a peak of 1, 'none' keeps the file's own level. Synthesised clips are always RMS 0.1",
    )
    cache_mb: float = Field(256.0, ge=0, description="memory for decoded, resampled folder clips, MiB")

    @model_validator(mode="after")
    def _kind_matches_fields(self) -> "NoiseSourceParams":
        if self.kind == "folder" and not self.folder:
            raise ValueError("folder is required when kind is 'folder' (a folder of .wav files, e.g. ESC-50)")
        if self.kind == "synth" and self.folder is not None:
            raise ValueError(f"folder is set ({self.folder!r}) but kind is 'synth'; set kind: folder to use it")
        if self.kind == "synth" and self.categories is not None:
            raise ValueError("categories select ESC-50 clips and need kind: folder")
        return self

    def build(self, sample_rate: int) -> NoiseSource:
        if self.kind == "folder":
            assert self.folder is not None
            return FolderNoise(
                self.folder, sample_rate, categories=self.categories, normalize=self.normalize, cache_mb=self.cache_mb
            )
        return SynthNoise(sample_rate, self.synth_kinds, bank=self.synth_bank, bank_seconds=self.synth_bank_seconds)
