"""The small projection MLP that brings an encoder's features to the policy's token width."""

from torch import nn


def projection_mlp(in_dim: int, out_dim: int, hidden: int | None) -> nn.Module:
    if not hidden:
        return nn.Linear(in_dim, out_dim)
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.Mish(), nn.Linear(hidden, out_dim))
