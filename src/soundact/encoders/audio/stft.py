"""The STFT shared by the magnitude, magnitude+phase and mono representations (torchaudio)."""

from __future__ import annotations

import torch
import torchaudio
from torch import nn

from .params import StftParams


def stft_shape(num_samples: int, p: StftParams) -> tuple[int, int]:
    """(frequency bins, frames) of :class:`ComplexStft` for a window of ``num_samples`` (centred frames)."""
    return p.n_fft // 2 + 1, num_samples // p.hop_length + 1


class ComplexStft(nn.Module):
    """[B, C, S] waveforms -> complex [B, C, n_fft//2+1, S//hop+1]."""

    def __init__(self, p: StftParams):
        super().__init__()
        self.spec = torchaudio.transforms.Spectrogram(
            n_fft=p.n_fft, win_length=p.win_length, hop_length=p.hop_length, power=None, center=True
        )

    def forward(self, audio: torch.Tensor) -> torch.Tensor:
        return self.spec(audio)


def magnitude(z: torch.Tensor) -> torch.Tensor:
    """``|z|`` of a complex spectrogram, as ``hypot`` of its real and imaginary parts: the same values (to float
    rounding) as ``z.abs()``, whose complex kernel is slower (measurements: docs/performance.md, "Where the CPU
    defaults come from")."""
    return torch.hypot(z.real, z.imag)


def compress(mag: torch.Tensor, how: str) -> torch.Tensor:
    return torch.log1p(mag) if how == "log1p" else mag
