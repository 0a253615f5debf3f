"""Frames as the policy sees them: one function for training windows and for the runner alike."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def to_policy_images(frames: torch.Tensor, size: int) -> torch.Tensor:
    """uint8 ``[T, H, W, 3]`` -> float ``[T, 3, size, size]`` in [0, 1] (antialiased bilinear resize)."""
    if frames.dim() != 4 or frames.shape[-1] != 3:
        raise ValueError(f"frames: expected [T, H, W, 3] RGB, got {list(frames.shape)}")
    x = frames.permute(0, 3, 1, 2).float() / 255.0
    if x.shape[-2:] != (size, size):
        x = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return x.clamp_(0.0, 1.0)
