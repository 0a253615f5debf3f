"""The interface every fusion implements."""

from __future__ import annotations

import torch
from torch import nn

from ..specs import ComponentParams


class Fusion(nn.Module):
    """Maps tokens ``[B, N, width]`` plus a modality id per token (``LongTensor[N]``; 0 = vision,
    1 = audio, 2+ = plugin modalities) to one vector ``[B, width]``.

    Built as ``cls(params, width=..., n_tokens=..., n_modalities=...)``. A fusion that sets ``wants_modality_ids``
    also gets ``modality_ids=(id per token, ...)``, for a layout that must be known before its parameters are made.
    """

    Params: type[ComponentParams] = ComponentParams
    wants_modality_ids: bool = False

    def __init__(self, params: ComponentParams, *, width: int, n_tokens: int, n_modalities: int):
        super().__init__()
        self.params = params
        self.width = width
        self.n_tokens = n_tokens
        self.n_modalities = n_modalities

    def forward(self, tokens: torch.Tensor, modality_ids: torch.Tensor) -> torch.Tensor:  # pragma: no cover
        raise NotImplementedError
