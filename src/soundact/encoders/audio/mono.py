"""One channel only: the downmix (L+R)/2 or a single microphone. The paper's "Audio-Visual (Mono)" row.

Without a second channel there is no level or time difference, so direction must come from loudness changes
as the arm moves.
"""

from __future__ import annotations

from torch import nn

from .params import MonoParams
from .spectrogram_encoder import SpectrogramEncoder
from .stft import ComplexStft, StftParams, compress, magnitude


class _MonoMagnitude(nn.Module):
    def __init__(self, p: StftParams, source: str):
        super().__init__()
        self.stft = ComplexStft(p)
        self.compression = p.compression
        self.source = source

    def forward(self, audio):
        if self.source == "downmix":
            x = audio.mean(dim=1, keepdim=True)
        else:
            x = audio[:, :1] if self.source == "left" else audio[:, 1:2]
        return compress(magnitude(self.stft(x)), self.compression)


class MonoEncoder(SpectrogramEncoder):
    """1-channel STFT magnitude -> ResNet-18 -> MLP."""

    Params = MonoParams

    def build_frontend(self, params: MonoParams):
        if params.source == "right" and self.channels < 2:
            raise ValueError("audio_encoder.params.source is 'right' but the recording has one channel")
        return _MonoMagnitude(params.stft, params.source), 1
