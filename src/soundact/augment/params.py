"""The augmentations' parameters: plain pydantic models, importable without torch.

Kept apart from the augmentations themselves so that reading and validating a spec (``soundact spec validate``)
never imports torch; each augmentation's ``Params`` is the model defined here.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Literal, get_args

from pydantic import Field, model_validator

from ..specs import ComponentParams, StrictModel

if TYPE_CHECKING:
    from .noise_sources import NoiseSource


SynthKind = Literal["tone", "beep", "babble", "clicks", "chords"]


# -- params ----------------------------------------------------------------------------------------
class NoiseSourceParams(StrictModel):
    """Which noise clips an audio augmentation mixes in."""

    kind: Literal["synth", "folder"] = Field(
        "synth", description="'synth': clips synthesised locally (no download); 'folder': WAV files from `folder`"
    )
    folder: str | None = Field(
        None,
        description="folder of .wav files: ESC-50's layout (audio/*.wav + meta/esc50.csv) or any folder, searched "
        "recursively; required when kind is 'folder'. Checked when the augmentation is built",
    )
    categories: list[str] | None = Field(
        None, description="ESC-50 categories to draw from (needs meta/esc50.csv); every clip when unset"
    )
    synth_kinds: list[SynthKind] = Field(
        default_factory=lambda: list(get_args(SynthKind)),
        min_length=1,
        description="kinds of synthesised clip, drawn uniformly (repeat one to weight it): "
        "tone, beep, babble (speech-like), clicks (keyboard typing), chords (music-like)",
    )
    synth_bank: int = Field(
        256,
        ge=0,
        description="synthesised clips kept and reused (clip i always the same, made on first use), cropped at "
        "random like recordings; 0 synthesises every clip afresh (slower: a few ms each)",
    )
    synth_bank_seconds: float = Field(4.0, gt=0, description="length of each bank clip, seconds")
    normalize: Literal["rms", "peak", "none"] = Field(
        "rms",
        description="level of each folder clip before the gain/SNR: 'rms' scales it to RMS 0.1 (-20 dBFS), 'peak' "
        "to a peak of 1, 'none' keeps the file's own level. Synthesised clips are always RMS 0.1",
    )
    cache_mb: float = Field(256.0, ge=0, description="memory for decoded, resampled folder clips, MiB")

    @model_validator(mode="after")
    def _kind_matches_fields(self) -> NoiseSourceParams:
        if self.kind == "folder" and not self.folder:
            raise ValueError("folder is required when kind is 'folder' (a folder of .wav files, e.g. ESC-50)")
        if self.kind == "synth" and self.folder is not None:
            raise ValueError(f"folder is set ({self.folder!r}) but kind is 'synth'; set kind: folder to use it")
        if self.kind == "synth" and self.categories is not None:
            raise ValueError("categories select ESC-50 clips and need kind: folder")
        return self

    def build(self, sample_rate: int) -> NoiseSource:
        from .noise_sources import FolderNoise, SynthNoise  # they need torch; reading a spec must not

        if self.kind == "folder":
            assert self.folder is not None
            return FolderNoise(
                self.folder, sample_rate, categories=self.categories, normalize=self.normalize, cache_mb=self.cache_mb
            )
        return SynthNoise(sample_rate, self.synth_kinds, bank=self.synth_bank, bank_seconds=self.synth_bank_seconds)


Level = Literal["gain", "gain_db", "snr_db"]


#: the range each level kind gets when a spec gives none
DEFAULT_LEVEL_RANGE: dict[str, tuple[float, float]] = {
    "gain": (0.25, 1.0),
    "gain_db": (-12.0, 0.0),
    "snr_db": (-5.0, 15.0),
}


class NoiseMixParams(ComponentParams):
    """Parameters every noise augmentation has."""

    p: float = Field(0.5, ge=0.0, le=1.0, description="probability that a sample gets a noise clip (the paper: 0.5)")
    level: Level = Field(
        "snr_db",
        description="how loud the clip is: 'snr_db' relative to the clean window (SNR = 10 log10 of the window's "
        "mean power per channel over the clip's mean power), 'gain' a linear factor, 'gain_db' a factor in dB",
    )
    level_range: tuple[float, float] = Field(
        DEFAULT_LEVEL_RANGE["snr_db"],
        description="[low, high], drawn uniformly per sample in the level's unit; default per level: "
        "snr_db [-5, 15], gain [0.25, 1], gain_db [-12, 0]. The paper's form is level gain, range [1, 1]",
    )
    snr_floor_db: float = Field(
        -50.0,
        le=0.0,
        description="with level snr_db, the clean window's power is floored at this (dB re. 1), so a silent "
        "window gets noise at snr_floor_db - snr instead of an infinite gain",
    )
    noise: NoiseSourceParams = Field(default_factory=NoiseSourceParams, description="where the noise clips come from")

    @model_validator(mode="before")
    @classmethod
    def _range_follows_level(cls, data: Any) -> Any:
        # each level has its own unit, so a spec that only changes `level` gets that level's default
        # range, written into the resolved spec
        if isinstance(data, dict) and "level_range" not in data and data.get("level") in DEFAULT_LEVEL_RANGE:
            data = {**data, "level_range": DEFAULT_LEVEL_RANGE[data["level"]]}
        return data

    @model_validator(mode="after")
    def _range_is_valid(self) -> NoiseMixParams:
        lo, hi = self.level_range
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"level_range must be finite, got [{lo}, {hi}]")
        if lo > hi:
            raise ValueError(f"level_range must be [low, high] with low <= high, got [{lo}, {hi}]")
        if self.level == "gain" and lo < 0:
            raise ValueError(f"a linear gain range cannot be negative, got [{lo}, {hi}] (use level gain_db for dB)")
        return self


SpatialMode = Literal["complementary", "independent", "equal_power"]


class SpatialNoiseParams(NoiseMixParams):
    mode: SpatialMode = Field(
        "complementary",
        description="how the clip is split between left and right: 'complementary' (s, 1-s), the paper's, keeps "
        "L+R; 'independent' (s_L, s_R), the workshop version; 'equal_power' (sqrt(s), sqrt(1-s)) keeps the energy",
    )


class BackgroundNoiseParams(NoiseMixParams):
    pass


class RandomCropParams(ComponentParams):
    scale: float = Field(0.95, gt=0.0, le=1.0, description="crop side as a fraction of the image side (the paper: 0.95)")
    same_for_frames: bool = Field(
        True, description="one crop for all the observation steps of a sample (false: each frame its own)"
    )


class ColorJitterParams(ComponentParams):
    brightness: float = Field(0.3, ge=0.0, description="brightness factor drawn from [max(0, 1-b), 1+b]")
    contrast: float = Field(0.4, ge=0.0, description="contrast factor drawn from [max(0, 1-c), 1+c]")
    saturation: float = Field(0.5, ge=0.0, description="saturation factor drawn from [max(0, 1-s), 1+s]")
    hue: float = Field(0.08, ge=0.0, le=0.5, description="hue shift drawn from [-h, h], in turns of the colour wheel")
