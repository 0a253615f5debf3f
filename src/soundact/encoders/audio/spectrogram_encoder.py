"""Spectrogram front-end + ResNet-18 + MLP: what every built-in audio representation shares.

A representation file only says how to turn waveforms into a ``[B, channels, freq, frames]`` image
(:meth:`SpectrogramEncoder.build_frontend`); this class adds the backbone, the projection and the tokens.
The front-end is an ``nn.Module`` so it runs on the model's device, batched.
"""

from __future__ import annotations

import torch
from pydantic import Field, field_validator
from torch import nn

from ...specs import MAX_WIDTH, ComponentParams
from ..mlp import projection_mlp
from ..resnet_backbone import ResNetParams, build_resnet18
from .base import AudioEncoder


class SpectrogramParams(ComponentParams):
    backbone: ResNetParams = Field(default_factory=ResNetParams, description="the ResNet-18 over the spectrogram")
    mlp_hidden: int = Field(
        512, ge=0, le=MAX_WIDTH, description="hidden width of the projection MLP (0: one linear layer)"
    )
    input_pool: tuple[int, int] = Field(
        (1, 1), description="average-pool the spectrogram by (freq, time) before the backbone: a cheaper, coarser input"
    )

    @field_validator("input_pool")
    @classmethod
    def _positive(cls, v: tuple[int, int]) -> tuple[int, int]:
        if min(v) < 1 or max(v) > 1024:
            raise ValueError(f"input_pool factors must be in [1, 1024], got {list(v)}")
        return v


class SpectrogramEncoder(AudioEncoder):
    Params = SpectrogramParams

    def __init__(self, params: SpectrogramParams, **context):
        super().__init__(params, **context)
        self.frontend, in_chans = self.build_frontend(params)
        self.backbone = build_resnet18(params.backbone, in_chans)
        self.project = projection_mlp(self.backbone.num_features, self.out_dim, params.mlp_hidden)
        pool_h, pool_w = params.input_pool
        pool = (pool_h, pool_w)
        self.pool = nn.AvgPool2d(pool, ceil_mode=True) if pool != (1, 1) else nn.Identity()

    def build_frontend(self, params) -> tuple[nn.Module, int]:  # pragma: no cover - interface
        """(module mapping [B, C, S] waveforms to [B, K, F, T], K)."""
        raise NotImplementedError

    def spectrogram(self, audio: torch.Tensor) -> torch.Tensor:
        # the STFT stays in float32 even under bf16 autocast: its dynamic range needs it
        with torch.autocast(device_type=audio.device.type, enabled=False):
            return self.frontend(audio.float())

    def forward(self, audio: torch.Tensor) -> torch.Tensor:
        feats = self.backbone(self.pool(self.spectrogram(audio)))
        return self.project(feats).unsqueeze(1)  # [B, 1, out_dim]
