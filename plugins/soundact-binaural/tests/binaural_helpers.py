"""Helpers for the plugin's tests: small (CPU-sized) models and stereo signals with a known delay."""

from __future__ import annotations

from pathlib import Path

import torch

PLUGIN_ROOT = Path(__file__).resolve().parents[1]
SOUNDACT_ROOT = PLUGIN_ROOT.parents[1]  # the soundact checkout this example lives in

SMALL = {"backbone": {"channels": [8, 16, 32, 64]}, "mlp_hidden": 32}
RATE = 16000


def delayed_pair(delay: int, num_samples: int, batch: int = 2, seed: int = 0) -> torch.Tensor:
    """White noise on both channels with ``right(t) = left(t - delay)``: [batch, 2, num_samples]."""
    g = torch.Generator().manual_seed(seed)
    pad = abs(delay) + 1
    x = torch.randn(batch, num_samples + 2 * pad, generator=g) * 0.1
    left = x[:, pad : pad + num_samples]
    right = x[:, pad - delay : pad - delay + num_samples]
    return torch.stack([left, right], dim=1)


def build(cls, *, channels: int = 2, num_samples: int = RATE, out_dim: int = 16, **params):
    return cls(cls.Params.model_validate({**SMALL, **params}), out_dim=out_dim, sample_rate=RATE,
               num_samples=num_samples, channels=channels)
