"""The interface every action head implements."""

from __future__ import annotations

import torch
from torch import nn

from ..specs import ComponentParams


class ActionHead(nn.Module):
    """Predicts normalised action trajectories ``[B, horizon, action_dim]`` (values in about [-1, 1]) from a
    conditioning vector ``[B, cond_dim]``.

    Built as ``cls(params, action_dim=..., horizon=..., cond_dim=...)``.
    """

    Params: type[ComponentParams] = ComponentParams

    def __init__(self, params: ComponentParams, *, action_dim: int, horizon: int, cond_dim: int):
        super().__init__()
        self.params = params
        self.action_dim = action_dim
        self.horizon = horizon
        self.cond_dim = cond_dim

    def compute_loss(self, cond: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:  # pragma: no cover
        """Scalar training loss for normalised ``actions`` given ``cond``."""
        raise NotImplementedError

    @torch.no_grad()
    def sample(self, cond: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:  # pragma: no cover
        """Normalised action trajectories ``[B, horizon, action_dim]``."""
        raise NotImplementedError
