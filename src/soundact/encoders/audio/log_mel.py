"""Log-mel spectrograms of both channels (ManiWAV's representation: n_fft 400, hop 160, 64 mels).

The mel filterbank pools neighbouring bins, which blurs the fine spectral level differences between the
channels; the paper finds it less reliable for localisation. Scaled by a fixed affine map (not per sample),
so the absolute level difference between channels survives.
"""

from __future__ import annotations

import torch
import torchaudio
from torch import nn

from .params import LogMelParams, MelParams
from .spectrogram_encoder import SpectrogramEncoder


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
