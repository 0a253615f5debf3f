"""The plugin's parameter models, importable without torch.

Declared under ``soundact.audio_encoders.params`` in pyproject.toml, so ``soundact spec validate`` checks a spec
naming these encoders without importing torch. Optional for a plugin: without it, soundact imports the encoder
itself to read its ``Params``.
"""

from __future__ import annotations

from pydantic import Field, model_validator

from soundact.encoders.audio.params import SpectrogramParams, StftParams


class BinauralCuesParams(SpectrogramParams):
    stft: StftParams = Field(default_factory=StftParams, description="the STFT both channels go through")
    ild_clip_db: float = Field(
        20.0, gt=0, description="ILD is clipped to +-this many dB, then scaled to [-1, 1]"
    )
    magnitude_floor: float = Field(
        1e-3, gt=0, description="added to |L| and |R| before their ratio, so near-silent bins give an ILD near 0"
    )


class GccPhatParams(SpectrogramParams):
    frame_length: int = Field(512, ge=16, description="samples per GCC frame (512 = 32 ms at 16 kHz)")
    hop_length: int = Field(160, ge=1, description="samples between frames (160 = 10 ms at 16 kHz)")
    mic_spacing_m: float = Field(0.15, gt=0, description="distance between the microphones, metres")
    speed_of_sound: float = Field(343.0, gt=0, description="m/s")
    lag_margin: int = Field(2, ge=0, description="lags kept beyond the spacing's travel time, samples")
    max_lag: int | None = Field(
        None, ge=0, description="lags kept either side of 0; None derives it from mic_spacing_m and the sample rate"
    )
    window: bool = Field(True, description="Hann-taper each frame before the FFT")

    @model_validator(mode="after")
    def _lag_fits(self) -> GccPhatParams:
        if self.max_lag is not None and self.max_lag >= self.frame_length:
            raise ValueError(f"max_lag ({self.max_lag}) must be smaller than frame_length ({self.frame_length})")
        return self
