"""The paper's representation: the STFT magnitude of both channels stacked as a 2-channel image.

Keeping the channels separate keeps the inter-channel level difference that carries the direction;
dropping the phase avoids what reflections and arm motion do to it.
"""

from __future__ import annotations

from torch import nn

from .params import StftMagnitudeParams
from .spectrogram_encoder import SpectrogramEncoder
from .stft import ComplexStft, StftParams, compress, magnitude


class _Magnitude(nn.Module):
    def __init__(self, p: StftParams):
        super().__init__()
        self.stft = ComplexStft(p)
        self.compression = p.compression

    def forward(self, audio):
        return compress(magnitude(self.stft(audio)), self.compression)


class StftMagnitudeEncoder(SpectrogramEncoder):
    """2-channel (left, right) STFT magnitude -> ResNet-18 -> MLP."""

    Params = StftMagnitudeParams

    def build_frontend(self, params: StftMagnitudeParams):
        return _Magnitude(params.stft), self.channels
