"""The audio encoders' parameters: plain pydantic models, importable without torch.

Kept apart from the encoders so that reading and validating a spec (``soundact spec validate``) never imports
torch; each encoder's ``Params`` is the model defined here. A plugin's encoder extends :class:`SpectrogramParams`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from ...specs import MAX_WIDTH, ComponentParams, StrictModel
from ..params import ResNetParams


class StftParams(StrictModel):
    n_fft: int = Field(512, ge=8, le=65536, description="FFT size (the paper: 512 at 16 kHz)")
    win_length: int = Field(400, ge=2, le=65536, description="window length in samples (the paper: 400 = 25 ms)")
    hop_length: int = Field(160, ge=1, le=65536, description="hop in samples (the paper: 160 = 10 ms)")
    compression: Literal["none", "log1p"] = Field(
        "log1p", description="magnitude compression; log1p keeps level ratios as differences, bounded at silence"
    )

    @model_validator(mode="after")
    def _window_fits(self) -> StftParams:
        if self.win_length > self.n_fft:
            raise ValueError(f"win_length ({self.win_length}) cannot exceed n_fft ({self.n_fft})")
        return self


class SpectrogramParams(ComponentParams):
    backbone: ResNetParams = Field(default_factory=ResNetParams, description="the ResNet-18 over the spectrogram")
    mlp_hidden: int = Field(
        512, ge=0, le=MAX_WIDTH, description="hidden width of the projection MLP (0: one linear layer)"
    )
    input_pool: tuple[int, int] = Field(
        (1, 1), description="average-pool the spectrogram by (freq, time) before the backbone: a cheaper, coarser input"
    )

    @field_validator("input_pool")
    @classmethod
    def _positive(cls, v: tuple[int, int]) -> tuple[int, int]:
        if min(v) < 1 or max(v) > 1024:
            raise ValueError(f"input_pool factors must be in [1, 1024], got {list(v)}")
        return v


class StftMagnitudeParams(SpectrogramParams):
    stft: StftParams = Field(default_factory=StftParams)


class StftMagPhaseParams(SpectrogramParams):
    stft: StftParams = Field(default_factory=StftParams)


class MelParams(StrictModel):
    n_fft: int = Field(400, ge=8)
    win_length: int | None = Field(None, description="window length; None means n_fft")
    hop_length: int = Field(160, ge=1)
    n_mels: int = Field(64, ge=1)
    f_min: float = Field(0.0, ge=0)
    f_max: float | None = Field(None, description="upper band edge in Hz; None means Nyquist")
    log_floor: float = Field(1e-6, gt=0, description="added before the log so silence stays finite")

    @model_validator(mode="after")
    def _check(self) -> MelParams:
        if self.win_length is not None and self.win_length > self.n_fft:
            raise ValueError(f"win_length ({self.win_length}) cannot exceed n_fft ({self.n_fft})")
        return self


class LogMelParams(SpectrogramParams):
    mel: MelParams = Field(default_factory=MelParams)


class MonoParams(SpectrogramParams):
    source: Literal["downmix", "left", "right"] = Field("downmix", description="which single channel to hear")
    stft: StftParams = Field(default_factory=StftParams)
