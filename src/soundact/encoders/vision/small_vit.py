"""A small ViT (timm's VisionTransformer) for low resolutions: the [CLS] token per frame."""

from __future__ import annotations

from timm.models.vision_transformer import VisionTransformer
from torch import nn

from .base import VisionEncoder
from .frames import IMAGENET_MEAN, IMAGENET_STD, normalise, per_frame
from .params import SmallViTParams


class SmallViTEncoder(VisionEncoder):
    Params = SmallViTParams

    def __init__(self, params: SmallViTParams, **context):
        super().__init__(params, **context)
        if self.image_size % params.patch_size:
            raise ValueError(
                f"vision_encoder.params.patch_size ({params.patch_size}) must divide "
                f"observation.image_size ({self.image_size})"
            )
        self.vit = VisionTransformer(
            img_size=self.image_size, patch_size=params.patch_size, embed_dim=params.embed_dim,
            depth=params.depth, num_heads=params.num_heads, num_classes=0, global_pool="token",
        )
        self.project = nn.Linear(params.embed_dim, self.out_dim)

    def forward(self, images):
        return per_frame(lambda x: self.project(self.vit(normalise(x, IMAGENET_MEAN, IMAGENET_STD))), images)
