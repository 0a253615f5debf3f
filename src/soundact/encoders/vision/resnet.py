"""A ResNet-18 per frame: small enough to train on a CPU at low resolution (the CPU profile's vision)."""

from __future__ import annotations

from ..mlp import projection_mlp
from ..resnet_backbone import build_resnet18
from ..weights import load_weights
from .base import VisionEncoder
from .frames import IMAGENET_MEAN, IMAGENET_STD, normalise, per_frame
from .params import ResNetEncoderParams


class ResNetEncoder(VisionEncoder):
    Params = ResNetEncoderParams
    channels_last_on_cpu = True  # a ResNet-18: NHWC convolutions are faster at inference (see the policy)

    def __init__(self, params: ResNetEncoderParams, **context):
        super().__init__(params, **context)
        self.backbone = build_resnet18(params.backbone, in_chans=3)
        load_weights(self.backbone, params.weights, "resnet18")
        self.project = projection_mlp(self.backbone.num_features, self.out_dim, params.mlp_hidden)

    def forward(self, images):
        return per_frame(lambda x: self.project(self.backbone(normalise(x, IMAGENET_MEAN, IMAGENET_STD))), images)
