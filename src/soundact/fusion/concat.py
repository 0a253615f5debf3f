"""Concatenate every modality token and map them with an MLP to one vector (the simple baseline)."""

from __future__ import annotations

from torch import nn

from .base import Fusion
from .params import ConcatParams


class ConcatFusion(Fusion):
    Params = ConcatParams

    def __init__(self, params: ConcatParams, **context):
        super().__init__(params, **context)
        self.mlp = nn.Sequential(
            nn.Linear(self.n_tokens * self.width, params.hidden),
            nn.Mish(),
            nn.Dropout(params.dropout),
            nn.Linear(params.hidden, self.width),
        )

    def forward(self, tokens, modality_ids):
        return self.mlp(tokens.flatten(1))
