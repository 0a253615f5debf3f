"""The interface every augmentation implements."""

from __future__ import annotations

from typing import ClassVar, Literal

import torch
from torch import nn

from ..specs import ComponentParams


class Augmentation(nn.Module):
    """Transforms a training batch of one modality; the identity in eval mode.

    ``modality == "audio"``: waveforms ``[B, C, S]`` at ``sample_rate``.
    ``modality == "vision"``: frames ``[B, T, 3, H, W]`` float in [0, 1].
    Built as ``cls(params, sample_rate=..., image_size=...)``; ``forward(x, generator=None)``.
    """

    Params: type[ComponentParams] = ComponentParams
    modality: ClassVar[Literal["audio", "vision"]]

    def __init__(self, params: ComponentParams, *, sample_rate: int, image_size: int):
        super().__init__()
        self.params = params
        self.sample_rate = sample_rate
        self.image_size = image_size

    def forward(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:  # pragma: no cover
        raise NotImplementedError
