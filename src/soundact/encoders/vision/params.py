"""The vision encoders' parameters: plain pydantic models, importable without torch (see :mod:`..audio.params`)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from ...specs import MAX_IMAGE_SIZE, MAX_WIDTH, ComponentParams
from ..params import ResNetParams


class ClipViTParams(ComponentParams):
    backend: Literal["timm", "open_clip"] = Field("timm", description="library that builds the ViT")
    architecture: str | None = Field(None, description="model name in the backend; None: its ViT-B/16 CLIP")
    weights: str | None = Field(
        None,
        description="local CLIP weights in OpenAI, open_clip or timm layout: a .safetensors/.pt/.bin file or a "
        "folder holding one; the projection is dropped ([CLS] is used); None = random",
    )
    quick_gelu: bool = Field(
        False,
        description="QuickGELU activations, as OpenAI trained CLIP: OpenAI's files are refused without it; "
        "set it too for OpenAI weights re-saved by open_clip/timm (a quickgelu architecture has it)",
    )
    freeze: bool = Field(False, description="keep the backbone fixed (only the projection trains)")


class ResNetEncoderParams(ComponentParams):
    backbone: ResNetParams = Field(default_factory=ResNetParams)
    weights: str | None = Field(None, description="local weights file for the backbone; None = random")
    mlp_hidden: int = Field(0, ge=0, le=MAX_WIDTH, description="hidden width of the projection (0: one linear layer)")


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
