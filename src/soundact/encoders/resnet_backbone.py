"""A ResNet-18 from timm, adapted to any input channel count and optionally GroupNorm'd.

Shared by the audio encoders (2-channel spectrogram "images") and the ResNet vision encoder. GroupNorm is the
default because BatchNorm's running statistics and an EMA of the weights do not mix (Diffusion Policy and
ManiWAV both swap it out); ``channels`` shrinks the stage widths for CPU-sized models.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator
from timm.models.resnet import BasicBlock, ResNet
from torch import nn

from ..specs import MAX_WIDTH, StrictModel


class ResNetParams(StrictModel):
    channels: list[int] = Field([64, 128, 256, 512], description="widths of the four ResNet-18 stages")
    norm: Literal["group", "batch"] = Field("group", description="GroupNorm (EMA-safe) or BatchNorm")
    groups: int = Field(8, ge=1, le=MAX_WIDTH, description="GroupNorm groups (capped at a stage's width)")

    @field_validator("channels")
    @classmethod
    def _four_positive(cls, v: list[int]) -> list[int]:
        if len(v) != 4 or any(not 1 <= c <= MAX_WIDTH for c in v):
            raise ValueError(f"expected four positive stage widths, at most {MAX_WIDTH}, got {v}")
        return v


def _group_norm(groups: int):
    def make(num_channels: int, **_: object) -> nn.GroupNorm:
        g = groups
        while num_channels % g:  # the largest group count <= groups that divides the width
            g -= 1
        return nn.GroupNorm(g, num_channels)

    return make


def build_resnet18(params: ResNetParams, in_chans: int) -> ResNet:
    """A pooled-feature ResNet-18 (``num_features == channels[-1]``)."""
    return ResNet(
        BasicBlock,  # type: ignore[arg-type]  # timm annotates the block class as an instance
        (2, 2, 2, 2),
        num_classes=0,
        in_chans=in_chans,
        channels=tuple(params.channels),
        stem_width=params.channels[0],
        norm_layer=_group_norm(params.groups) if params.norm == "group" else nn.BatchNorm2d,
    )
