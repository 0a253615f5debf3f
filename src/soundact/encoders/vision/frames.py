"""Helpers shared by the vision encoders: fold frames into the batch, normalise colours."""

from __future__ import annotations

import torch

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


def normalise(images: torch.Tensor, mean, std) -> torch.Tensor:
    m = images.new_tensor(mean).view(1, 3, 1, 1)
    s = images.new_tensor(std).view(1, 3, 1, 1)
    return (images - m) / s


def per_frame(fn, images: torch.Tensor) -> torch.Tensor:
    """Apply ``fn`` ([N, 3, H, W] -> [N, D]) to [B, T, 3, H, W] frames, giving [B, T, D]."""
    b, t = images.shape[:2]
    return fn(images.flatten(0, 1)).unflatten(0, (b, t))
