"""Spatial audio augmentation: a distractor clip mixed into the two channels at a random balance.

The paper's Eq. (1): ``x_L + s n``, ``x_R + (1 - s) n`` with ``s ~ U(0, 1)``, applied with probability p.
Identical noise on both channels (:mod:`.background_noise`) leaves the inter-channel cues untouched; a
random balance makes the distractor seem to come from anywhere between the microphones, so the policy
cannot rely on loudness alone.

Modes, and the property each one has (``n`` is the clip after its level):

- ``complementary`` (the paper's): scales ``(s, 1 - s)``. The added L + R is exactly ``n``: it preserves the
  *sum* of the channels (the mono downmix). The paper calls it energy preserving; the added energy is
  ``(s**2 + (1 - s)**2) * sum(n**2)``, between half and all of the clip's.
- ``independent`` (the project's workshop version): ``(s_L, s_R)`` drawn independently from U(0, 1); both
  the level (0 to 2x in the sum) and the balance vary.
- ``equal_power``: ``(sqrt(s), sqrt(1 - s))``; ``scale_L**2 + scale_R**2 == 1``, so the added energy
  summed over the channels is exactly the clip's, ``sum(n**2)``, at every balance.
"""

from __future__ import annotations

import torch

from ._mixing import MixDetails, NoiseMixAugmentation, mix
from .params import SpatialNoiseParams

__all__ = ["SpatialNoise", "SpatialNoiseParams", "MixDetails", "mix", "spatial_scales"]


def spatial_scales(mode: str, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Left/right factors ``[n, 2]`` (float64) for one of the spatial modes."""
    if mode == "independent":
        return torch.rand(n, 2, generator=generator, dtype=torch.float64)
    s = torch.rand(n, generator=generator, dtype=torch.float64)
    if mode == "complementary":
        return torch.stack([s, 1.0 - s], dim=1)
    if mode == "equal_power":
        return torch.stack([s.sqrt(), (1.0 - s).sqrt()], dim=1)
    raise ValueError(f"unknown spatial mode {mode!r}; expected complementary, independent or equal_power")


class SpatialNoise(NoiseMixAugmentation):
    """With probability p, mix a noise clip into a stereo batch ``[B, 2, S]`` at a random left/right balance."""

    Params = SpatialNoiseParams
    modality = "audio"

    def check_channels(self, channels: int) -> None:
        if channels != 2:
            raise ValueError(
                f"SpatialNoise needs stereo waveforms [B, 2, S] (left, right), got {channels} channel(s); "
                "use background_noise for other channel counts"
            )

    def draw_scales(self, n: int, channels: int, generator: torch.Generator | None) -> torch.Tensor:
        return spatial_scales(self.params.mode, n, generator)  # type: ignore[attr-defined]
