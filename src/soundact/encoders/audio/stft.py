"""The STFT shared by the magnitude, magnitude+phase and mono representations (torchaudio)."""

from __future__ import annotations

from typing import Literal

import torch
import torchaudio
from pydantic import Field, model_validator
from torch import nn

from ...specs import StrictModel


class StftParams(StrictModel):
    n_fft: int = Field(512, ge=8, le=65536, description="FFT size (the paper: 512 at 16 kHz)")
    win_length: int = Field(400, ge=2, le=65536, description="window length in samples (the paper: 400 = 25 ms)")
    hop_length: int = Field(160, ge=1, le=65536, description="hop in samples (the paper: 160 = 10 ms)")
    compression: Literal["none", "log1p"] = Field(
        "log1p", description="magnitude compression; log1p keeps level ratios as differences, bounded at silence"
    )

    @model_validator(mode="after")
    def _window_fits(self) -> StftParams:
        if self.win_length > self.n_fft:
            raise ValueError(f"win_length ({self.win_length}) cannot exceed n_fft ({self.n_fft})")
        return self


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


def compress(mag: torch.Tensor, how: str) -> torch.Tensor:
    return torch.log1p(mag) if how == "log1p" else mag
