"""Generalised cross-correlation with phase transform (GCC-PHAT) between the two channels (``gcc_phat``).

For each short frame the cross-spectrum ``conj(L) R`` is whitened to unit magnitude (the phase transform),
so the inverse FFT is a sharp peak at the time difference of arrival whatever the source's spectrum.
Only lags a sound can physically produce are kept: ``+-max_lag`` samples, by default the microphone
spacing's travel time at the sample rate plus a small margin. The result is a ``[frames, 2 max_lag + 1]``
image: how the direction of arrival evolves over the window.

Sign convention (shared with the ``binaural_cues`` IPD): a positive lag means the right channel is the
later one, i.e. the sound reached the left microphone first.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from soundact.encoders.audio.spectrogram_encoder import SpectrogramEncoder

from ._checks import check_batch, require_samples, require_stereo
from .params import GccPhatParams

NAME = "gcc_phat"


def default_max_lag(sample_rate: int, mic_spacing_m: float = 0.15, speed_of_sound: float = 343.0,
                    margin: int = 2) -> int:
    """Largest lag a source can cause between microphones ``mic_spacing_m`` apart, plus ``margin`` samples."""
    travel = mic_spacing_m / speed_of_sound * sample_rate
    return math.ceil(travel - 1e-9) + margin  # 1e-9: 7.000000001 samples is still 7


def gcc_lags(max_lag: int) -> torch.Tensor:
    """The lag (in samples) of each column of :func:`gcc_phat`'s output."""
    return torch.arange(-max_lag, max_lag + 1)


def gcc_phat(left: torch.Tensor, right: torch.Tensor, *, max_lag: int, frame_length: int = 512,
             hop_length: int = 160, window: bool = True, eps: float = 1e-12) -> torch.Tensor:
    """Frame-wise GCC-PHAT of ``left`` and ``right`` (``[..., S]``, same shape) -> ``[..., frames, 2 max_lag + 1]``.

    Column ``k`` is lag ``k - max_lag`` (see :func:`gcc_lags`); frames are ``(S - frame_length) // hop + 1``
    windows with no padding. Values are in [-1, 1]: 1 at a lag where the frames match exactly up to gain
    and spectrum; silent frames give 0.
    """
    if left.shape != right.shape:
        raise ValueError(f"gcc_phat: left and right must have the same shape, got {list(left.shape)} and "
                         f"{list(right.shape)}")
    if not 0 <= max_lag < frame_length:
        raise ValueError(f"gcc_phat: max_lag must be in [0, frame_length), got {max_lag} with frame_length "
                         f"{frame_length}")
    if left.shape[-1] < frame_length:
        raise ValueError(f"gcc_phat: signals of {left.shape[-1]} samples are shorter than one frame "
                         f"({frame_length})")
    lf = left.unfold(-1, frame_length, hop_length)  # [..., frames, frame_length]
    rf = right.unfold(-1, frame_length, hop_length)
    if window:  # a taper keeps the frame edges from adding a broadband (lag-0 biased) component
        w = torch.hann_window(frame_length, periodic=False, dtype=lf.dtype, device=lf.device)
        lf, rf = lf * w, rf * w
    n = 2 * frame_length  # zero-padding: lags up to frame_length - 1 do not wrap around
    cross = torch.fft.rfft(lf, n=n).conj() * torch.fft.rfft(rf, n=n)
    cc = torch.fft.irfft(cross / (cross.abs() + eps), n=n)  # cc[..., k] = sum_t l(t) r(t + k), whitened
    # negative lags sit at the end of the circular correlation (an empty slice when max_lag is 0)
    return torch.cat([cc[..., n - max_lag:], cc[..., : max_lag + 1]], dim=-1)


class GccPhat(nn.Module):
    """[B, 2, S] waveforms -> [B, 1, frames, 2 max_lag + 1]."""

    def __init__(self, max_lag: int, frame_length: int, hop_length: int, window: bool):
        super().__init__()
        self.max_lag, self.frame_length, self.hop_length, self.window = max_lag, frame_length, hop_length, window

    def forward(self, audio: torch.Tensor) -> torch.Tensor:
        g = gcc_phat(audio[:, 0], audio[:, 1], max_lag=self.max_lag, frame_length=self.frame_length,
                     hop_length=self.hop_length, window=self.window)
        return g.unsqueeze(1)


class GccPhatEncoder(SpectrogramEncoder):
    """Frame-wise GCC-PHAT over the physically possible lags -> ResNet-18 -> MLP (binaural plugin)."""

    Params = GccPhatParams

    def build_frontend(self, params: GccPhatParams):
        require_stereo(NAME, self.channels)
        require_samples(NAME, self.num_samples, params.frame_length, f"params.frame_length is {params.frame_length}")
        max_lag = params.max_lag
        if max_lag is None:
            max_lag = default_max_lag(self.sample_rate, params.mic_spacing_m, params.speed_of_sound,
                                      params.lag_margin)
            if max_lag >= params.frame_length:
                raise ValueError(
                    f"{NAME}: mic_spacing_m {params.mic_spacing_m} at {self.sample_rate} Hz gives max_lag {max_lag}, "
                    f"which does not fit in params.frame_length {params.frame_length}; raise frame_length"
                )
        self.max_lag = max_lag
        self.n_frames = (self.num_samples - params.frame_length) // params.hop_length + 1
        return GccPhat(max_lag, params.frame_length, params.hop_length, params.window), 1

    def forward(self, audio: torch.Tensor) -> torch.Tensor:
        check_batch(NAME, audio)
        return super().forward(audio)
