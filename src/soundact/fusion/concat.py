"""Concatenate every modality token and map them with an MLP to one vector (the simple baseline)."""

from __future__ import annotations

from pydantic import Field
from torch import nn

from ..specs import MAX_WIDTH, ComponentParams
from .base import Fusion


class ConcatParams(ComponentParams):
    hidden: int = Field(1024, ge=1, le=MAX_WIDTH, description="hidden width of the MLP")
    dropout: float = Field(0.0, ge=0, lt=1)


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
