"""Spectrogram front-end + ResNet-18 + MLP: what every built-in audio representation shares.

A representation file only says how to turn waveforms into a ``[B, channels, freq, frames]`` image
(:meth:`SpectrogramEncoder.build_frontend`); this class adds the backbone, the projection and the tokens.
The front-end is an ``nn.Module`` so it runs on the model's device, batched.
"""

from __future__ import annotations

import torch
from torch import nn

from ..mlp import projection_mlp
from ..resnet_backbone import build_resnet18
from .base import AudioEncoder
from .params import SpectrogramParams


class SpectrogramEncoder(AudioEncoder):
    Params = SpectrogramParams
    channels_last_on_cpu = True  # a ResNet-18: NHWC convolutions are faster at inference (see the policy)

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
