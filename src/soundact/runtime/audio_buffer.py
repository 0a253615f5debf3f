"""A rolling stereo audio buffer fed block by block, read as the policy's window.

Blocks arrive at the microphones' rate (48 kHz); the policy wants the last ``seconds`` at its own rate
(16 kHz). The buffer keeps raw samples and resamples only when a window is read (once per predicted chunk),
with torchaudio, so nothing is cut or aliased. Until ``seconds`` of audio have arrived the window is
zero-padded at its start, as the training windows are at an episode's start.
"""

from __future__ import annotations

import numpy as np
import torch
import torchaudio

from ..errors import SoundactError


class AudioInputError(SoundactError, ValueError):
    pass


class StereoRingBuffer:
    def __init__(self, channels: int, input_rate: int, seconds: float, output_rate: int):
        if input_rate <= 0 or output_rate <= 0:
            raise AudioInputError(f"sample rates must be positive (got input {input_rate}, output {output_rate})")
        self.channels = channels
        self.input_rate = int(input_rate)
        self.output_rate = int(output_rate)
        self.seconds = seconds
        self.capacity = int(round(seconds * input_rate))
        self.out_samples = int(round(seconds * output_rate))
        self._buf = np.zeros((channels, self.capacity), dtype=np.float32)
        self._filled = 0

    def reset(self) -> None:
        self._buf[:] = 0.0
        self._filled = 0

    def push(self, block, sample_rate: int) -> None:
        """Append a block ``[channels, n]`` recorded at ``sample_rate``."""
        if int(sample_rate) != self.input_rate:
            raise AudioInputError(
                f"audio block at {sample_rate} Hz, but this buffer was set up for {self.input_rate} Hz "
                "(resample the stream first, or build the runner with audio_rate=<the stream's rate>)"
            )
        x = np.asarray(block, dtype=np.float32)
        if x.ndim != 2 or x.shape[0] != self.channels:
            raise AudioInputError(f"audio block: expected [channels={self.channels}, samples], got {list(x.shape)}")
        if not np.isfinite(x).all():
            raise AudioInputError("audio block contains NaN or Inf values")
        n = x.shape[1]
        if n >= self.capacity:
            self._buf[:] = x[:, -self.capacity:]
        else:
            self._buf[:, :-n] = self._buf[:, n:]
            self._buf[:, -n:] = x
        self._filled = min(self.capacity, self._filled + n)

    def window(self) -> torch.Tensor:
        """The last ``seconds`` at the output rate, ``[channels, out_samples]`` (zero-padded at the start)."""
        x = torch.from_numpy(self._buf.copy())
        if self.input_rate != self.output_rate:
            x = torchaudio.functional.resample(x, self.input_rate, self.output_rate)
        if x.shape[-1] != self.out_samples:  # rounding of odd rate ratios
            x = torch.nn.functional.pad(x, (max(0, self.out_samples - x.shape[-1]), 0))[..., -self.out_samples:]
        return x
