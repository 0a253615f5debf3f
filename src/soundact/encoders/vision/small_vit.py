"""A small ViT (timm's VisionTransformer) for low resolutions: the [CLS] token per frame."""

from __future__ import annotations

from pydantic import Field, model_validator
from timm.models.vision_transformer import VisionTransformer
from torch import nn

from ...specs import MAX_IMAGE_SIZE, MAX_WIDTH, ComponentParams
from .base import VisionEncoder
from .frames import IMAGENET_MEAN, IMAGENET_STD, normalise, per_frame


class SmallViTParams(ComponentParams):
    patch_size: int = Field(8, ge=2, le=MAX_IMAGE_SIZE)
    embed_dim: int = Field(192, ge=8, le=MAX_WIDTH)
    depth: int = Field(4, ge=1, le=64)
    num_heads: int = Field(3, ge=1, le=256)

    @model_validator(mode="after")
    def _heads_divide(self) -> SmallViTParams:
        if self.embed_dim % self.num_heads:
            raise ValueError(f"embed_dim ({self.embed_dim}) must be divisible by num_heads ({self.num_heads})")
        return self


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
