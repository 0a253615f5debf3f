"""A ResNet-18 per frame: small enough to train on a CPU at low resolution (the CPU profile's vision)."""

from __future__ import annotations

from pydantic import Field

from ...specs import MAX_WIDTH, ComponentParams
from ..mlp import projection_mlp
from ..resnet_backbone import ResNetParams, build_resnet18
from ..weights import load_weights
from .base import VisionEncoder
from .frames import IMAGENET_MEAN, IMAGENET_STD, normalise, per_frame


class ResNetEncoderParams(ComponentParams):
    backbone: ResNetParams = Field(default_factory=ResNetParams)
    weights: str | None = Field(None, description="local weights file for the backbone; None = random")
    mlp_hidden: int = Field(0, ge=0, le=MAX_WIDTH, description="hidden width of the projection (0: one linear layer)")


class ResNetEncoder(VisionEncoder):
    Params = ResNetEncoderParams

    def __init__(self, params: ResNetEncoderParams, **context):
        super().__init__(params, **context)
        self.backbone = build_resnet18(params.backbone, in_chans=3)
        load_weights(self.backbone, params.weights, "resnet18")
        self.project = projection_mlp(self.backbone.num_features, self.out_dim, params.mlp_hidden)

    def forward(self, images):
        return per_frame(lambda x: self.project(self.backbone(normalise(x, IMAGENET_MEAN, IMAGENET_STD))), images)
