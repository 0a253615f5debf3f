"""A ResNet-18 from timm, adapted to any input channel count and optionally GroupNorm'd.

Shared by the audio encoders (2-channel spectrogram "images") and the ResNet vision encoder. GroupNorm is the
default because BatchNorm's running statistics and an EMA of the weights do not mix (Diffusion Policy and
ManiWAV both swap it out); ``channels`` shrinks the stage widths for CPU-sized models.
"""

from __future__ import annotations

from typing import cast

from timm.models.resnet import BasicBlock, ResNet, downsample_conv
from torch import nn

from .params import ResNetParams


def _group_norm(groups: int):
    def make(num_channels: int, **_: object) -> nn.GroupNorm:
        g = groups
        while num_channels % g:  # the largest group count <= groups that divides the width
            g -= 1
        return nn.GroupNorm(g, num_channels)

    return make


def build_resnet18(params: ResNetParams, in_chans: int) -> ResNet:
    """A pooled-feature ResNet-18 (``num_features == channels[-1]``)."""
    norm = _group_norm(params.groups) if params.norm == "group" else nn.BatchNorm2d
    model = ResNet(
        BasicBlock,  # type: ignore[arg-type]  # timm annotates the block class as an instance
        (2, 2, 2, 2),
        num_classes=0,
        in_chans=in_chans,
        channels=tuple(params.channels),
        norm_layer=norm,
    )
    if params.stem_width is not None and params.stem_width != model.conv1.out_channels:
        _narrow_stem(model, params.stem_width, params.channels[0], in_chans, norm)
    return model


def _narrow_stem(model: ResNet, width: int, first_stage: int, in_chans: int, norm) -> None:
    """Rebuild the stem at ``width`` channels: timm's plain 7x7 stem is 64 wide whatever the stages are, which
    in a narrow network is the widest, costliest layer (and its max-pool the slowest op) of the whole encoder. The
    first stage's first block then takes ``width`` inputs (a 1x1 projection only if it differs from the stage)."""
    stem = nn.Conv2d(in_chans, width, kernel_size=7, stride=2, padding=3, bias=False)
    model.conv1 = stem  # type: ignore[assignment]  # timm types conv1 as the deep stem's Sequential
    model.bn1 = norm(width)
    projection = downsample_conv(width, first_stage, kernel_size=1, norm_layer=norm) if width != first_stage else None
    first = BasicBlock(width, first_stage, downsample=projection, norm_layer=norm)
    for m in [stem, *first.modules()]:  # timm's own initialisation for what was replaced
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
    first.zero_init_last()
    cast(nn.Sequential, model.layer1)[0] = first
