"""The paper's fusion: a Transformer encoder over the visual and audio tokens.

Each token gets a learned modality embedding and a learned position embedding; a learned summary token is
prepended and its output is the fused vector (``pool: mean`` averages the outputs instead). Self-attention lets
the policy weigh audio when the target is out of view and vision once it is in view.
"""

from __future__ import annotations

import torch
from torch import nn

from .base import Fusion
from .params import AttentionParams


class AttentionFusion(Fusion):
    Params = AttentionParams
    params: AttentionParams  # (the base stores any ComponentParams)

    def __init__(self, params: AttentionParams, **context):
        super().__init__(params, **context)
        if self.width % params.heads:
            raise ValueError(f"fusion.params.heads ({params.heads}) must divide the policy width ({self.width})")
        layer = nn.TransformerEncoderLayer(
            d_model=self.width, nhead=params.heads, dim_feedforward=params.ff_mult * self.width,
            dropout=params.dropout, activation="gelu", batch_first=True, norm_first=True,
        )
        self.encoder = nn.TransformerEncoder(layer, num_layers=params.depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(self.width)
        self.modality = nn.Embedding(self.n_modalities, self.width)
        self.position = nn.Parameter(torch.zeros(1, self.n_tokens, self.width))
        self.summary = nn.Parameter(torch.zeros(1, 1, self.width))
        nn.init.normal_(self.position, std=0.02)
        nn.init.normal_(self.summary, std=0.02)

    def forward(self, tokens, modality_ids):
        x = tokens + self.position + self.modality(modality_ids).unsqueeze(0)
        if self.params.pool == "token":
            x = torch.cat([self.summary.expand(x.shape[0], -1, -1), x], dim=1)
        y = self.norm(self.encoder(x))
        return y[:, 0] if self.params.pool == "token" else y.mean(dim=1)
