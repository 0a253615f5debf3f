"""Per-step spatial features of a stereo frame: what an audio memory is fed at every control step.

For each frame (the last ``frame_s`` seconds of stereo audio at a step), restricted to a frequency band:
- ``level``: the band's mean power in dBFS, / 60 (0 is full scale, -1 is -60 dBFS);
- ``ild``: the inter-channel level difference in dB (left over right), / 20, clipped to [-1.5, 1.5];
- ``lag``: the inter-channel delay at the GCC-PHAT peak, / the largest delay searched, in [-1, 1]
  (positive: the left channel lags, the source is on the right);
- ``peak``: the GCC-PHAT peak height in [0, 1], how coherent the two channels are (a confidence).

One function serves training (every step of an episode at once) and the runner (one frame per step), so the
memory sees the same numbers in both. Torch throughout: batched FFTs on whatever device the policy is on.
"""

from __future__ import annotations

import functools
import math

import torch

N_FEATURES = 4
LEVEL, ILD, LAG, PEAK = range(N_FEATURES)
_EPS = 1e-10


def spatial_features(frames: torch.Tensor, rate: int, band_hz: tuple[float, float], max_lag_s: float) -> torch.Tensor:
    """``frames`` [..., 2, N] (left, right) -> features [..., 4] (see the module docstring)."""
    frames = frames.float()
    n = frames.shape[-1]
    window, band, norm, n_band = _frame_constants(n, int(rate), (float(band_hz[0]), float(band_hz[1])),
                                                  str(frames.device))
    spec = torch.fft.rfft(frames * window, n=2 * n)  # zero-padded: GCC without circular wrap
    spec = spec * band
    power = spec.real.square() + spec.imag.square()  # [..., 2, F]
    p_left, p_right = power[..., 0, :].sum(-1) / norm, power[..., 1, :].sum(-1) / norm
    level_db = 10 * torch.log10((p_left + p_right) / 2 + _EPS)
    ild_db = 10 * torch.log10((p_left + _EPS) / (p_right + _EPS))
    cross = spec[..., 0, :] * spec[..., 1, :].conj()
    phat = cross / (cross.abs() + _EPS)
    cc = torch.fft.irfft(phat, n=2 * n) * (2 * n) / n_band  # a perfectly coherent pair peaks at 1
    max_lag = max(1, min(n - 1, int(math.ceil(max_lag_s * rate))))
    lags = torch.cat([cc[..., -max_lag:], cc[..., : max_lag + 1]], dim=-1)  # lag -max_lag .. +max_lag
    peak, at = lags.max(dim=-1)
    lag = (at - max_lag).float() / max_lag
    silent = (p_left + p_right) < _EPS
    return torch.stack([
        (level_db / 60.0).clamp(-2.0, 0.5),
        (ild_db / 20.0).clamp(-1.5, 1.5).masked_fill(silent, 0.0),
        lag.masked_fill(silent, 0.0),
        peak.clamp(0.0, 1.0).masked_fill(silent, 0.0),
    ], dim=-1)


@functools.lru_cache(maxsize=16)
def _frame_constants(n: int, rate: int, band_hz: tuple[float, float], device: str):
    """The window, the band's mask and the level's normalisation for frames of ``n`` samples: made once, since the
    runner computes one frame's features at every control step."""
    window = torch.hann_window(n, periodic=False, device=device)
    freqs = torch.fft.rfftfreq(2 * n, 1.0 / rate, device=device)
    band = (freqs >= band_hz[0]) & (freqs <= band_hz[1])
    norm = float((window.square().sum() * n).item()) / 2.0  # a full-scale sine in the band reads about 0 dB
    return window, band, norm, max(int(band.sum()), 1)


def frame_samples(frame_s: float, rate: int) -> int:
    return max(16, int(round(frame_s * rate)))


def episode_features(audio: torch.Tensor, ends: torch.Tensor, rate: int, frame: int, band_hz: tuple[float, float],
                     max_lag_s: float) -> torch.Tensor:
    """Features of every step of one episode: ``audio`` [2+, n] at ``rate``, ``ends`` [T] the index (into
    ``audio``) where each step's frame ends; samples before the episode's start read as zeros."""
    pad = torch.nn.functional.pad(audio[:2].float(), (frame, 0))
    idx = ends.long().clamp(0, audio.shape[-1]) + frame  # in the padded stream
    offsets = torch.arange(-frame, 0, device=audio.device)
    frames = pad[:, idx[:, None] + offsets[None, :]]  # [2, T, frame]
    return spatial_features(frames.permute(1, 0, 2), rate, band_hz, max_lag_s)
