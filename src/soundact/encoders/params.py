"""Parameters shared by the encoders: the ResNet-18 backbone. Importable without torch or timm."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator

from ..specs import MAX_WIDTH, StrictModel


class ResNetParams(StrictModel):
    channels: list[int] = Field([64, 128, 256, 512], description="widths of the four ResNet-18 stages")
    norm: Literal["group", "batch"] = Field("group", description="GroupNorm (EMA-safe) or BatchNorm")
    groups: int = Field(8, ge=1, le=MAX_WIDTH, description="GroupNorm groups (capped at a stage's width)")
    stem_width: int | None = Field(
        None, ge=1, le=MAX_WIDTH,
        description="width of the 7x7 stem and its max-pool; None: timm's fixed 64, whatever the stage widths",
    )

    @field_validator("channels")
    @classmethod
    def _four_positive(cls, v: list[int]) -> list[int]:
        if len(v) != 4 or any(not 1 <= c <= MAX_WIDTH for c in v):
            raise ValueError(f"expected four positive stage widths, at most {MAX_WIDTH}, got {v}")
        return v
