"""The audio memories' parameters: plain pydantic models, importable without torch (spec validation needs no torch)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from ..specs import ComponentParams


class MemoryParams(ComponentParams):
    """What every memory shares: the per-step spatial features it is fed and how much history training unrolls."""

    history_steps: int = Field(
        200, ge=2, le=2000,
        description="control steps of per-step features each training window carries (10 s at 20 Hz); the memory "
                    "is unrolled over them from the episode's start where it is shorter; at run time the state "
                    "carries the whole episode",
    )
    frame_s: float = Field(0.064, gt=0.004, le=0.5, description="length of the audio frame each step's features "
                                                                 "are computed on, seconds (ending at that step)")
    band_hz: tuple[float, float] = Field(
        (2000.0, 5000.0),
        description="frequency band of the features, Hz: the target's (the simulator's alarm beeps at 2.6-3.4 kHz); "
                    "other sounds outside it do not move the memory",
    )
    max_lag_s: float = Field(0.0006, gt=0, le=0.01, description="largest inter-channel delay searched (GCC-PHAT), "
                                                                "seconds: the microphone spacing / 343 m/s, plus margin")
    token_dropout: float = Field(
        0.0, ge=0, lt=1,
        description="in training, the fraction of windows whose memory token is zeroed (the policy must then act on "
                    "what it sees and hears now, so it cannot lean on the memory once the target is in view); "
                    "never at run time",
    )

    @model_validator(mode="after")
    def _band(self):
        lo, hi = self.band_hz
        if not 0 <= lo < hi:
            raise ValueError(f"band_hz must be (low, high) with 0 <= low < high, got {self.band_hz}")
        return self


class NoMemoryParams(ComponentParams):
    pass


class BearingLatchParams(MemoryParams):
    threshold_db: float = Field(-45.0, ge=-120, le=0, description="band level (dBFS) above which a step counts as "
                                                                   "hearing the source")
    half_life_s: float = Field(30.0, gt=0, le=3600, description="how fast older heard steps lose weight against newer "
                                                                 "ones, seconds (silence alone changes no estimate)")
    horizon_s: float = Field(10.0, gt=0, le=600, description="the age (seconds since last heard) that reads as 1")


class OracleLatchParams(MemoryParams):
    cue: Literal["position", "bearing", "lateral"] = Field(
        "position",
        description="what it tells: the source's true position relative to the arm (direction and distance); "
                    "only its true horizontal bearing from where it was heard (no distance); or only what a perfect "
                    "pair of microphones along the world y axis could tell from there: the cosine of the angle "
                    "between that axis and the ray to the source (a cone, no distance and no front/back)",
    )
    mic_center: tuple[float, float, float] = Field(
        (-0.02, 0.0, 0.16),
        description="for cue 'lateral': the microphones' midpoint relative to the arm's position, m (the "
                    "simulator's rig: the camera's offset from the tip)",
    )
    source_z: float = Field(0.05, ge=-1, le=2, description="for cue 'lateral': the source's height in the world "
                                                           "frame, m (the simulator's clock emits at 5 cm)")
    threshold_db: float = Field(-45.0, ge=-120, le=0, description="band level (dBFS) above which a step counts as "
                                                                   "hearing the source (as bearing_latch's)")
    horizon_s: float = Field(10.0, gt=0, le=600, description="the age (seconds since last heard) that reads as 1")


class GruMemoryParams(MemoryParams):
    hidden: int = Field(64, ge=4, le=1024, description="GRU hidden size (the memory's state)")
