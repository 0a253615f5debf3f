"""The ResNet backbone's stem width: timm's 64 by default (older checkpoints load), narrowed on request."""

from __future__ import annotations

import pytest
import torch
from pydantic import ValidationError

from soundact.encoders.resnet_backbone import ResNetParams, build_resnet18

NARROW = [16, 32, 64, 128]


def test_default_stem_is_timms_64_wide_and_keeps_old_state_dict_keys():
    model = build_resnet18(ResNetParams(channels=NARROW), in_chans=2)
    assert model.conv1.out_channels == 64
    assert model.layer1[0].downsample is not None  # 64 -> 16 needs timm's projection
    assert "layer1.0.downsample.0.weight" in model.state_dict()


def test_stem_as_wide_as_the_first_stage_has_no_projection():
    model = build_resnet18(ResNetParams(channels=NARROW, stem_width=16), in_chans=2)
    assert model.conv1.out_channels == 16 and model.conv1.in_channels == 2
    assert model.layer1[0].downsample is None
    assert model(torch.randn(2, 2, 40, 40)).shape == (2, 128)
    # timm's zero-init of the last norm in every residual branch holds for the rebuilt block too
    assert torch.count_nonzero(model.layer1[0].bn2.weight) == 0
    assert model.conv1.weight.std() > 0


def test_stem_wider_than_the_first_stage_projects():
    model = build_resnet18(ResNetParams(channels=NARROW, stem_width=24), in_chans=3)
    assert model.conv1.out_channels == 24 and model.layer1[0].downsample is not None
    assert model(torch.randn(1, 3, 32, 32)).shape == (1, 128)


def test_narrow_stem_is_cheaper():
    wide = build_resnet18(ResNetParams(channels=NARROW), in_chans=2)
    narrow = build_resnet18(ResNetParams(channels=NARROW, stem_width=16), in_chans=2)
    assert sum(p.numel() for p in narrow.parameters()) < sum(p.numel() for p in wide.parameters())


def test_bad_stem_width_is_refused():
    with pytest.raises(ValidationError, match="stem_width"):
        ResNetParams(channels=NARROW, stem_width=0)
