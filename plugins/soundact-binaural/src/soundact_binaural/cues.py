"""Interaural level and phase differences per time-frequency bin (``binaural_cues``).

The paper's STFT-magnitude image leaves the network to discover the level difference between the two
channels; this representation states the cues directly, the way binaural localisation models do:

- ILD: ``20 log10(|L| / |R|)`` in dB, clipped to ``+-ild_clip_db`` and scaled to [-1, 1]; positive when the
  left channel is louder.
- IPD: the angle of ``L conj(R)`` given as cos and sin (no wrap-around discontinuity at +-pi); positive
  when the right channel lags. Bins where either channel is silent give (0, 0): no phase to speak of.
- The mean log-magnitude of the two channels, so the network still sees what is sounding and how loudly.

The STFT is the library's (:class:`soundact.encoders.audio.stft.ComplexStft`), and so are the backbone and
projection (via :class:`SpectrogramEncoder`), so the CPU profile's ``backbone``/``mlp_hidden`` apply here too.
"""

from __future__ import annotations

import torch
from torch import nn

from soundact.encoders.audio.spectrogram_encoder import SpectrogramEncoder
from soundact.encoders.audio.stft import ComplexStft, compress

from ._checks import check_batch, require_samples, require_stereo
from .params import BinauralCuesParams

NAME = "binaural_cues"


class BinauralCues(nn.Module):
    """[B, 2, S] waveforms -> [B, 4, F, T]: mean log-magnitude, ILD, cos IPD, sin IPD."""

    n_channels = 4

    def __init__(self, p: BinauralCuesParams):
        super().__init__()
        self.stft = ComplexStft(p.stft)
        self.compression = p.stft.compression
        self.clip_db = p.ild_clip_db
        self.floor = p.magnitude_floor

    def ild_db(self, z: torch.Tensor) -> torch.Tensor:
        """Unclipped ILD in dB from the complex STFT ``[B, 2, F, T]``; ``[B, F, T]``."""
        mag = z.abs()
        return 20.0 * torch.log10((mag[:, 0] + self.floor) / (mag[:, 1] + self.floor))

    def forward(self, audio: torch.Tensor) -> torch.Tensor:
        z = self.stft(audio)  # complex [B, 2, F, T]
        mag = z.abs()
        logmag = compress(mag, self.compression).mean(dim=1)
        ild = self.ild_db(z).clamp(-self.clip_db, self.clip_db) / self.clip_db
        cross = z[:, 0] * z[:, 1].conj()
        # cos/sin from the cross-spectrum itself: finite at silence, where angle() would be arbitrary
        norm = cross.abs() + torch.finfo(mag.dtype).tiny ** 0.5
        return torch.stack([logmag, ild, cross.real / norm, cross.imag / norm], dim=1)


class BinauralCuesEncoder(SpectrogramEncoder):
    """Interaural level and phase differences + mean log-magnitude -> ResNet-18 -> MLP (binaural plugin)."""

    Params = BinauralCuesParams

    def build_frontend(self, params: BinauralCuesParams):
        require_stereo(NAME, self.channels)
        # torchaudio's centred STFT reflect-pads n_fft // 2 samples, which needs a longer signal than that
        require_samples(NAME, self.num_samples, params.stft.n_fft // 2 + 1, f"stft.n_fft is {params.stft.n_fft}")
        return BinauralCues(params), BinauralCues.n_channels

    def forward(self, audio: torch.Tensor) -> torch.Tensor:
        check_batch(NAME, audio)
        return super().forward(audio)
