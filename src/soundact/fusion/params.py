"""The fusions' parameters: plain pydantic models, importable without torch (spec validation needs no torch)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from ..specs import MAX_WIDTH, ComponentParams


class ConcatParams(ComponentParams):
    hidden: int = Field(1024, ge=1, le=MAX_WIDTH, description="hidden width of the MLP")
    dropout: float = Field(0.0, ge=0, lt=1)


class AttentionParams(ComponentParams):
    depth: int = Field(2, ge=1, le=64, description="Transformer encoder layers")
    heads: int = Field(8, ge=1, le=256, description="attention heads (must divide the policy width)")
    ff_mult: int = Field(4, ge=1, le=64, description="feed-forward width as a multiple of the policy width")
    dropout: float = Field(0.0, ge=0, lt=1)
    pool: Literal["token", "mean"] = Field("token", description="summary token, or the mean of the outputs")


class PaperAttentionParams(ComponentParams):
    depth: int = Field(1, ge=1, le=64, description="post-norm Transformer encoder layers (the paper: 1)")
    heads: int = Field(8, ge=1, le=256, description="attention heads (must divide 2 x the policy width)")
    ff_mult: int = Field(4, ge=1, le=64, description="feed-forward width as a multiple of the token width (2 x width)")
    dropout: float = Field(0.0, ge=0, lt=1)
    activation: Literal["relu", "gelu"] = Field("relu", description="feed-forward activation (PyTorch's default: relu)")
