"""Background noise augmentation (ManiWAV's, the paper's "background aug" row): the same clip on every channel.

With probability p, ``x_c + n`` for every channel ``c``. The channel differences, which carry the
direction of the target sound, are left exactly as they were: this teaches robustness to a competing
sound's presence, not to its direction (see :mod:`.spatial_noise`). Unlike ManiWAV, clips are resampled to
the audio's rate and their level is controlled (gain or SNR).
"""

from __future__ import annotations

import torch

from ._mixing import MixDetails, NoiseMixAugmentation, mix
from .params import BackgroundNoiseParams

__all__ = ["BackgroundNoise", "BackgroundNoiseParams", "MixDetails", "mix"]


class BackgroundNoise(NoiseMixAugmentation):
    """With probability p, add the same noise clip to every channel of ``[B, C, S]``."""

    Params = BackgroundNoiseParams
    modality = "audio"

    def check_channels(self, channels: int) -> None:
        if channels < 1:
            raise ValueError(f"BackgroundNoise needs at least one channel, got {channels}")

    def draw_scales(self, n: int, channels: int, generator: torch.Generator | None) -> torch.Tensor:
        return torch.ones(n, channels, dtype=torch.float64)
