"""Magnitude and phase of both channels as a 4-channel image (the paper's ablation, after [14]).

Phase is given as the angle in radians scaled to [-1, 1]; the paper finds it hurts, since reflections and arm
motion make it unstable.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .params import StftMagPhaseParams
from .spectrogram_encoder import SpectrogramEncoder
from .stft import ComplexStft, StftParams, compress, magnitude


class _MagPhase(nn.Module):
    def __init__(self, p: StftParams):
        super().__init__()
        self.stft = ComplexStft(p)
        self.compression = p.compression

    def forward(self, audio):
        z = self.stft(audio)
        return torch.cat([compress(magnitude(z), self.compression), z.angle() / math.pi], dim=1)


class StftMagPhaseEncoder(SpectrogramEncoder):
    """[|L|, |R|, angle L, angle R] -> ResNet-18 -> MLP."""

    Params = StftMagPhaseParams

    def build_frontend(self, params: StftMagPhaseParams):
        return _MagPhase(params.stft), 2 * self.channels
