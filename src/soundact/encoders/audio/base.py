"""The interface every audio encoder implements."""

from __future__ import annotations

import torch
from torch import nn

from ...specs import ComponentParams


class AudioEncoder(nn.Module):
    """Maps a batch of waveforms ``[B, C, S]`` (C microphones, S samples at ``sample_rate``) to tokens
    ``[B, n_tokens, out_dim]``.

    Built as ``cls(params, out_dim=..., sample_rate=..., num_samples=..., channels=...)`` where ``params``
    is an instance of the class's ``Params`` model and the keywords come from the policy spec.
    """

    Params: type[ComponentParams] = ComponentParams
    n_tokens: int = 1
    #: lay this encoder's 2-D convolution weights out channels-last for CPU inference (see
    #: ``SoundActPolicy.channels_last_encoders``): worth it for a convolutional backbone, not for a ViT
    channels_last_on_cpu: bool = False

    def __init__(self, params: ComponentParams, *, out_dim: int, sample_rate: int, num_samples: int, channels: int):
        super().__init__()
        self.params = params
        self.out_dim = out_dim
        self.sample_rate = sample_rate
        self.num_samples = num_samples
        self.channels = channels

    def forward(self, audio: torch.Tensor) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError
