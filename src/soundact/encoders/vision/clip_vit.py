"""The paper's vision encoder: a CLIP ViT-B/16, one [CLS] token (768) per frame.

The architecture comes from timm (``vit_base_patch16_clip_224``); weights load from a local file: a timm
checkpoint, or an OpenAI / open_clip CLIP checkpoint, which timm's converter maps onto the same model. Without
a file the model is randomly initialised and a log line says so.
"""

from __future__ import annotations

import timm
from pydantic import Field
from timm.models.vision_transformer import checkpoint_filter_fn
from torch import nn

from ...specs import ComponentParams
from ..weights import load_weights
from .base import VisionEncoder
from .frames import CLIP_MEAN, CLIP_STD, normalise, per_frame


class ClipViTParams(ComponentParams):
    architecture: str = Field("vit_base_patch16_clip_224", description="timm ViT architecture name")
    weights: str | None = Field(None, description="local weights file (.safetensors, .pt/.bin); None = random")
    freeze: bool = Field(False, description="keep the backbone fixed (only the projection trains)")


class ClipViTEncoder(VisionEncoder):
    Params = ClipViTParams

    def __init__(self, params: ClipViTParams, **context):
        super().__init__(params, **context)
        try:
            self.vit = timm.create_model(
                params.architecture, pretrained=False, num_classes=0, img_size=self.image_size, global_pool="token"
            )
        except RuntimeError as exc:
            raise ValueError(f"vision_encoder.params.architecture: timm cannot build {params.architecture!r}: {exc}")
        load_weights(self.vit, params.weights, "clip_vit", convert=checkpoint_filter_fn)
        if params.freeze:
            self.vit.requires_grad_(False)
        width = self.vit.num_features
        self.project = nn.Identity() if width == self.out_dim else nn.Linear(width, self.out_dim)

    def forward(self, images):
        return per_frame(lambda x: self.project(self.vit(normalise(x, CLIP_MEAN, CLIP_STD))), images)
