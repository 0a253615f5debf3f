"""The interface every vision encoder implements."""

from __future__ import annotations

import torch
from torch import nn

from ...specs import ComponentParams


class VisionEncoder(nn.Module):
    """Maps frames ``[B, T, 3, H, W]`` (float in [0, 1], H = W = ``image_size``) to tokens ``[B, T, out_dim]``.

    Built as ``cls(params, out_dim=..., image_size=..., n_frames=...)``.
    """

    Params: type[ComponentParams] = ComponentParams
    #: lay this encoder's 2-D convolution weights out channels-last for CPU inference (see
    #: ``SoundActPolicy.channels_last_encoders``): worth it for a convolutional backbone, not for a ViT
    channels_last_on_cpu: bool = False

    def __init__(self, params: ComponentParams, *, out_dim: int, image_size: int, n_frames: int):
        super().__init__()
        self.params = params
        self.out_dim = out_dim
        self.image_size = image_size
        self.n_frames = n_frames

    @property
    def n_tokens(self) -> int:
        return self.n_frames

    def forward(self, images: torch.Tensor) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError
