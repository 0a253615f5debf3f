"""A regression head: an MLP maps the conditioning vector straight to the whole action chunk.

The baseline against the diffusion head: one forward pass, no sampling noise, but a single mean trajectory
(it averages modes that a diffusion head keeps apart, e.g. "go left" and "go right").
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .base import ActionHead
from .params import MlpParams

_ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "gelu": nn.GELU,
    "mish": nn.Mish,
    "silu": nn.SiLU,
    "tanh": nn.Tanh,
}


class MlpHead(ActionHead):
    """Regresses ``[B, horizon, action_dim]`` from ``cond [B, cond_dim]``; MSE loss."""

    Params = MlpParams

    def __init__(self, params: MlpParams | dict, *, action_dim: int, horizon: int, cond_dim: int):
        if not isinstance(params, MlpParams):
            params = MlpParams.model_validate(params)
        for name, value in (("action_dim", action_dim), ("horizon", horizon), ("cond_dim", cond_dim)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        super().__init__(params, action_dim=action_dim, horizon=horizon, cond_dim=cond_dim)
        layers: list[nn.Module] = []
        width = cond_dim
        for hidden in params.hidden_dims:
            layers.append(nn.Linear(width, hidden))
            if params.layer_norm:
                layers.append(nn.LayerNorm(hidden))
            layers.append(_ACTIVATIONS[params.activation]())
            if params.dropout > 0:
                layers.append(nn.Dropout(params.dropout))
            width = hidden
        layers.append(nn.Linear(width, horizon * action_dim))
        self.net = nn.Sequential(*layers)

    def _check_cond(self, cond: torch.Tensor) -> None:
        if cond.ndim != 2 or cond.shape[1] != self.cond_dim:
            raise ValueError(f"cond must have shape [B, {self.cond_dim}], got {tuple(cond.shape)}")

    def forward(self, cond: torch.Tensor, *, dropout: bool = True) -> torch.Tensor:
        self._check_cond(cond)
        h = cond
        for layer in self.net:
            # sampling skips dropout even in train mode (no train/eval toggling, which is not thread-safe)
            if dropout or not isinstance(layer, nn.Dropout):
                h = layer(h)
        return h.view(cond.shape[0], self.horizon, self.action_dim)

    def compute_loss(self, cond: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        expected = (cond.shape[0], self.horizon, self.action_dim)
        if tuple(actions.shape) != expected:
            raise ValueError(f"actions must have shape {list(expected)}, got {list(actions.shape)}")
        return F.mse_loss(self(cond).float(), actions.float())

    @torch.no_grad()
    def sample(self, cond: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        # deterministic regression: the generator is accepted for interface compatibility and not used
        return self(cond, dropout=False).float()
