"""Log-mel spectrograms of both channels (ManiWAV's representation: n_fft 400, hop 160, 64 mels).

The mel filterbank pools neighbouring bins, which blurs the fine spectral level differences between the
channels; the paper finds it less reliable for localisation. Scaled by a fixed affine map (not per sample),
so the absolute level difference between channels survives.
"""

from __future__ import annotations

import torch
import torchaudio
from pydantic import Field, model_validator
from torch import nn

from ...specs import StrictModel
from .spectrogram_encoder import SpectrogramEncoder, SpectrogramParams


class MelParams(StrictModel):
    n_fft: int = Field(400, ge=8)
    win_length: int | None = Field(None, description="window length; None means n_fft")
    hop_length: int = Field(160, ge=1)
    n_mels: int = Field(64, ge=1)
    f_min: float = Field(0.0, ge=0)
    f_max: float | None = Field(None, description="upper band edge in Hz; None means Nyquist")
    log_floor: float = Field(1e-6, gt=0, description="added before the log so silence stays finite")

    @model_validator(mode="after")
    def _check(self) -> MelParams:
        if self.win_length is not None and self.win_length > self.n_fft:
            raise ValueError(f"win_length ({self.win_length}) cannot exceed n_fft ({self.n_fft})")
        return self


class LogMelParams(SpectrogramParams):
    mel: MelParams = Field(default_factory=MelParams)


class _LogMel(nn.Module):
    def __init__(self, p: MelParams, sample_rate: int):
        super().__init__()
        if p.f_max is not None and p.f_max > sample_rate / 2:
            raise ValueError(f"mel.f_max ({p.f_max} Hz) is above the Nyquist frequency ({sample_rate / 2} Hz)")
        self.mel = torchaudio.transforms.MelSpectrogram(
            sample_rate=sample_rate, n_fft=p.n_fft, win_length=p.win_length, hop_length=p.hop_length,
            n_mels=p.n_mels, f_min=p.f_min, f_max=p.f_max, power=2.0,
        )
        self.floor = p.log_floor

    def forward(self, audio):
        # log10 power in roughly [-6, 2] mapped to about [-1, 1]
        return (torch.log10(self.mel(audio) + self.floor) + 2.0) / 4.0


class LogMelEncoder(SpectrogramEncoder):
    """Per-channel log-mel -> ResNet-18 -> MLP."""

    Params = LogMelParams

    def build_frontend(self, params: LogMelParams):
        return _LogMel(params.mel, self.sample_rate), self.channels
