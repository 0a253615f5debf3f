"""A rolling stereo audio buffer fed block by block, read as the policy's window.

Blocks arrive at the microphones' rate (48 kHz); the policy wants the last ``seconds`` at its own rate
(16 kHz). The buffer keeps raw samples and resamples only when a window is read (once per predicted chunk),
with torchaudio, so nothing is cut or aliased. Until ``seconds`` of audio have arrived the window is
zero-padded at its start, as the training windows are at an episode's start.

Blocks are ``[channels, samples]``: float in [-1, 1], or integer PCM, which is scaled to [-1, 1]
(int8 / 128, int16 / 32768, int32 / 2**31; uint8 is 8-bit WAV PCM, offset 128: ``(x - 128) / 128``).
Anything else (empty, non-numeric, complex, NaN/Inf, another channel count, floats beyond +-1.5 that
cannot be normalised audio) is refused with an :class:`AudioInputError` naming what was wrong.
"""

from __future__ import annotations

import math
from numbers import Real

import numpy as np
import torch
import torchaudio

from ..specs import MAX_AUDIO_CHANNELS, MAX_AUDIO_RATE, MAX_AUDIO_SECONDS
from .errors import AudioInputError

# integer PCM -> float: divide by the magnitude of the type's most negative value (offset first for uint8)
_PCM_SCALE = {np.dtype(np.int8): (0.0, 128.0), np.dtype(np.int16): (0.0, 32768.0),
              np.dtype(np.int32): (0.0, 2147483648.0), np.dtype(np.uint8): (128.0, 128.0)}
# full scale is 1.0; a little headroom is allowed (some interfaces overshoot), beyond it the stream is not normalised
MAX_ABS_FLOAT = 1.5
# a step's block beyond this (s) is a stream that was not read step by step, not a late step
MAX_BLOCK_SECONDS = 60


def _positive_number(name: str, value, *, whole: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (Real, np.integer, np.floating)):
        raise AudioInputError(f"{name} must be a positive number, got {value!r} ({type(value).__name__})")
    v = float(value)
    if not math.isfinite(v) or v <= 0:
        raise AudioInputError(f"{name} must be a positive finite number, got {value!r}")
    if whole and v != round(v):
        raise AudioInputError(f"{name} must be a whole number of Hz, got {value!r}")
    return v


def check_sample_rate(name: str, value) -> int:
    """A sample rate as an int, or an AudioInputError naming ``name``."""
    rate = int(_positive_number(name, value, whole=True))
    if rate > MAX_AUDIO_RATE:  # the spec's bound: no interface records faster, and the buffer would not fit memory
        raise AudioInputError(f"{name} must be at most {MAX_AUDIO_RATE} Hz, got {value!r}")
    return rate


RESAMPLE_CONTEXT = 256  # input samples of context around a resampled tail (more than the sinc kernel's width)


class StereoRingBuffer:
    def __init__(self, channels: int, input_rate: int, seconds: float, output_rate: int):
        if isinstance(channels, bool) or not isinstance(channels, (int, np.integer)) or channels < 1:
            raise AudioInputError(f"audio channels must be a positive int, got {channels!r}")
        if channels > MAX_AUDIO_CHANNELS:
            raise AudioInputError(f"audio channels must be at most {MAX_AUDIO_CHANNELS}, got {channels!r}")
        self.channels = int(channels)
        self.input_rate = check_sample_rate("audio input rate", input_rate)
        self.output_rate = check_sample_rate("audio output rate (the policy's)", output_rate)
        self.seconds = _positive_number("audio window seconds", seconds)
        if self.seconds > MAX_AUDIO_SECONDS:
            raise AudioInputError(f"audio window seconds must be at most {MAX_AUDIO_SECONDS}, got {seconds!r}")
        self.capacity = int(round(self.seconds * self.input_rate))
        self.out_samples = int(round(self.seconds * self.output_rate))
        if self.capacity < 1 or self.out_samples < 1:
            raise AudioInputError(
                f"audio window of {self.seconds} s holds no sample at {self.input_rate} Hz in / {self.output_rate} Hz out"
            )
        self._buf = np.zeros((self.channels, self.capacity), dtype=np.float32)
        self._filled = 0
        self.written = 0  # samples appended since the last reset: where a step's audio ends, for reading it later
        self._tail_resampler: torch.nn.Module | None = None

    def reset(self) -> None:
        self._buf[:] = 0.0
        self._filled = 0
        self.written = 0

    def check_block(self, block, sample_rate) -> np.ndarray:
        """Validate a block and return it as float32 ``[channels, n]`` in [-1, 1]; nothing is stored.

        The runner checks a whole observation before it changes any state, so checking and appending are apart.
        """
        rate = check_sample_rate("audio block sample rate", sample_rate)
        if rate != self.input_rate:
            raise AudioInputError(
                f"audio block at {rate} Hz, but this buffer was set up for {self.input_rate} Hz "
                "(resample the stream first, or build the runner with audio_rate=<the stream's rate>)"
            )
        try:
            x = np.asarray(block)
        except (ValueError, TypeError) as exc:  # ragged nested lists
            raise AudioInputError(f"audio block is not an array of samples ({exc})") from None
        kind = x.dtype.kind
        if kind == "c":
            raise AudioInputError(f"audio block is complex ({x.dtype}); pass real samples")
        if kind not in "iuf":
            raise AudioInputError(
                f"audio block must be numeric (float in [-1, 1] or integer PCM), got dtype {x.dtype}"
            )
        if x.ndim != 2 or x.shape[0] != self.channels:
            hint = ""
            if x.ndim == 2 and x.shape[1] == self.channels:
                hint = " (it looks like [samples, channels]: transpose it)"
            raise AudioInputError(
                f"audio block: expected [channels={self.channels}, samples], got {list(x.shape)}{hint}"
            )
        if x.shape[1] == 0:
            raise AudioInputError(f"audio block is empty (shape {list(x.shape)}); pass at least one sample")
        if x.shape[1] > MAX_BLOCK_SECONDS * self.input_rate:
            raise AudioInputError(
                f"audio block of {x.shape[1] / self.input_rate:.1f} s ({x.shape[1]} samples at {self.input_rate} Hz): "
                f"a step's block is what was recorded since the last step, and more than {MAX_BLOCK_SECONDS} s of it "
                "means the stream was not read step by step (reset() and start the episode again)"
            )
        if kind in "iu":
            if x.dtype not in _PCM_SCALE:
                raise AudioInputError(
                    f"audio block of dtype {x.dtype}: integer PCM must be int8, uint8, int16 or int32 "
                    "(or pass float32 in [-1, 1])"
                )
            offset, scale = _PCM_SCALE[x.dtype]
            return ((x.astype(np.float32) - offset) / scale).astype(np.float32)
        x = x.astype(np.float32)
        if not np.isfinite(x).all():
            raise AudioInputError(f"audio block contains NaN or Inf values ({int((~np.isfinite(x)).sum())} samples)")
        peak = float(np.abs(x).max())
        if peak > MAX_ABS_FLOAT:
            raise AudioInputError(
                f"audio block is not normalised audio: peak |x| = {peak:.4g} > {MAX_ABS_FLOAT} (float samples are "
                "expected in [-1, 1]; pass integer PCM as its integer dtype, e.g. int16, to have it scaled)"
            )
        return x

    def append(self, x: np.ndarray) -> None:
        """Append a block already returned by :meth:`check_block`."""
        n = x.shape[1]
        if n >= self.capacity:
            self._buf[:] = x[:, -self.capacity:]
        else:
            self._buf[:, :-n] = self._buf[:, n:]
            self._buf[:, -n:] = x
        self._filled = min(self.capacity, self._filled + n)
        self.written += n

    def push(self, block, sample_rate: int) -> None:
        """Append a block ``[channels, n]`` recorded at ``sample_rate`` (checked first; a refused block changes nothing)."""
        self.append(self.check_block(block, sample_rate))

    def snapshot(self) -> np.ndarray:
        """A copy of the raw samples (cheap), for reading the window later or in another thread."""
        return self._buf.copy()

    def window_of(self, raw: np.ndarray) -> torch.Tensor:
        """The window ``[channels, out_samples]`` at the output rate from a :meth:`snapshot`."""
        x = torch.from_numpy(raw)
        if self.input_rate != self.output_rate:
            x = torchaudio.functional.resample(x, self.input_rate, self.output_rate)
        if x.shape[-1] != self.out_samples:  # rounding of odd rate ratios
            x = torch.nn.functional.pad(x, (max(0, self.out_samples - x.shape[-1]), 0))[..., -self.out_samples:]
        return x

    def latest(self, samples: int) -> torch.Tensor:
        """The last ``samples`` at the output rate, ``[channels, samples]``: only a short tail is resampled (with
        the resampler's context before it), so this is cheap enough to run at every control step."""
        return self.frames_ending_at([self.written], samples)[0]

    def tail_input_samples(self, samples: int) -> int:
        """How many input samples :meth:`frames_ending_at` reads for a frame of ``samples`` output samples."""
        ratio = self.input_rate / self.output_rate
        return min(self.capacity, int(np.ceil(samples * ratio)) + 2 * RESAMPLE_CONTEXT)

    def readable(self, end: int, samples: int) -> bool:
        """Whether the frame of ``samples`` output samples ending at ``end`` (a value of :attr:`written`) is still
        in the buffer."""
        return 0 <= self.written - end <= self.capacity - self.tail_input_samples(samples)

    def frames_ending_at(self, ends: list[int], samples: int) -> torch.Tensor:
        """``[len(ends), channels, samples]`` at the output rate: for each end (a value :attr:`written` had), the
        ``samples`` before it, each resampled from its own tail as :meth:`latest` would have done at that moment,
        all in one call (a runner reads the frames of a chunk's steps at once)."""
        need = self.tail_input_samples(samples)
        if not ends:
            return torch.zeros(0, self.channels, samples)
        starts = []
        for end in ends:
            if not self.readable(end, samples):
                raise AudioInputError(
                    f"audio ending at sample {end} is no longer in the {self.seconds} s buffer ({self.written} written)"
                )
            starts.append(self.capacity - (self.written - end) - need)
        x = torch.from_numpy(np.stack([self._buf[:, s:s + need] for s in starts]))
        if self.input_rate != self.output_rate:
            if self._tail_resampler is None:  # its sinc kernel made once, not at every step
                self._tail_resampler = torchaudio.transforms.Resample(self.input_rate, self.output_rate)
            x = self._tail_resampler(x)
        if x.shape[-1] < samples:
            x = torch.nn.functional.pad(x, (samples - x.shape[-1], 0))
        return x[..., -samples:]

    def window(self) -> torch.Tensor:
        """The last ``seconds`` at the output rate, ``[channels, out_samples]`` (zero-padded at the start)."""
        return self.window_of(self.snapshot())
