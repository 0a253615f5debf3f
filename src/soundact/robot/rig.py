"""The rig file: which microphones, camera and arm, their latencies, the workspace box and the speed limits.

A YAML file (read with ``yaml.safe_load``) validated by pydantic; unknown fields are refused. ``kind: real``
names devices (checked against what is plugged in when the rig is opened, see :mod:`.audio` and :mod:`.camera`);
``kind: sim`` drives the simulated ring-off task through the same loop, with fake microphones and camera fed from
the simulator and the simulator behind the arm protocol. ``sync`` is the synchroniser's own config
(:class:`soundact.data.sync.SyncConfig`): its ``latency`` offsets are applied to the live streams, and recordings
are synchronised with all of it, so the live observations line up the way the training data did.
See ``docs/robot.md`` for an example and how to measure the offsets.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic.dataclasses import dataclass as pydantic_dataclass

from ..data.sync import SyncConfig
from .errors import RigError

# the synchroniser's config, validated with unknown fields refused
if TYPE_CHECKING:
    _SyncModel = SyncConfig  # the same fields, to a type checker
else:
    _SyncModel = pydantic_dataclass(config=ConfigDict(extra="forbid", allow_inf_nan=False))(SyncConfig)
STREAMS = ("video", "audio", "pose", "gripper")


class _Strict(BaseModel):
    # no NaN or infinity anywhere: an infinite timeout or speed limit would switch that safety off
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


MAX_INPUTS = 256  # inputs of one audio device: more than any interface has (a larger number is a typo)


class InterfaceAudio(_Strict):
    """Two inputs of one multichannel interface (one clock): e.g. two condenser mics into a UMC404HD."""

    kind: Literal["interface"] = "interface"
    device: int | str = Field(description="device index or (part of) its name")
    channels: tuple[int, int] = Field((1, 2), description="the interface's inputs (1-based) for left and right")
    sample_rate: int = Field(48000, ge=8000, le=768000)
    block_size: int = Field(480, ge=16, le=65536, description="frames per callback")

    @field_validator("channels")
    @classmethod
    def _distinct(cls, v):
        if min(v) < 1 or max(v) > MAX_INPUTS or v[0] == v[1]:
            raise ValueError(f"two different inputs numbered from 1 to {MAX_INPUTS}, got {list(v)}")
        return v


class Mic(_Strict):
    device: int | str
    channel: int = Field(1, ge=1, le=MAX_INPUTS, description="input (1-based) of this device")
    offset_s: float = Field(0.0, ge=-1, le=1, description="extra lag of this mic's stamps (s), measured with the clap test")


class TwoMicsAudio(_Strict):
    """Two separate USB microphones (two clocks): the right one is resampled onto the left one's clock."""

    kind: Literal["two_devices"] = "two_devices"
    left: Mic
    right: Mic
    sample_rate: int = Field(48000, ge=8000, le=768000)
    block_size: int = Field(480, ge=16, le=65536)
    drift_window_s: float = Field(10.0, gt=1, le=3600, description="sliding window of the rate estimate, s")


class CameraConfig(_Strict):
    kind: Literal["opencv", "realsense"]
    device: int | str = Field(0, description="OpenCV index or path; RealSense serial number ('' = the only one)")
    width: int = Field(640, ge=16, le=8192)
    height: int = Field(480, ge=16, le=8192)
    fps: int = Field(30, ge=1, le=1000)
    timeout_s: float = Field(0.5, gt=0, le=5, description="no frame for this long is a failure (safe stop), at most 5 s")


class ArmConfig(_Strict):
    kind: Literal["franka", "ur"]
    host: str = Field(description="the arm's IP address (Franka FCI / UR controller)")
    dynamics_factor: float = Field(0.1, gt=0, le=1, description="franka: relative dynamics factor")
    gripper: bool = Field(True, description="franka: read the gripper width")
    gripper_max_width: float = Field(0.08, gt=0, le=1, description="franka: the width that reads as 1 (open), m")
    speed: float = Field(0.25, gt=0, le=3, description="ur: moveL speed, m/s")
    acceleration: float = Field(1.2, gt=0, le=20, description="ur: moveL acceleration, m/s^2")


MAX_REACH_M = 10.0  # metres from the arm's base: beyond any arm's reach, so a coordinate past it is a typo


class Workspace(_Strict):
    low: tuple[float, float, float]
    high: tuple[float, float, float]

    @model_validator(mode="after")
    def _ordered(self):
        if not all(math.isfinite(v) and abs(v) <= MAX_REACH_M for v in (*self.low, *self.high)):
            raise ValueError(f"low and high must be finite, within {MAX_REACH_M:g} m of the arm's base")
        if not all(lo < hi for lo, hi in zip(self.low, self.high)):
            raise ValueError(f"low must be below high on every axis, got low {list(self.low)} high {list(self.high)}")
        return self


class Limits(_Strict):
    # the upper bounds are above what the arms soundact drives can do (Franka: 1.7 m/s, 2.5 rad/s; UR: ~3 m/s)
    max_speed: float | None = Field(0.25, gt=0, le=3, description="end-effector speed (norm), m/s")
    max_axis_speed: float | None = Field(None, gt=0, le=3, description="speed along each axis, m/s")
    max_rotation_speed: float | None = Field(0.5, gt=0, le=6.3, description="rad/s (for actions with a rotation)")
    on_limit: Literal["clamp", "stop"] = Field("clamp", description="clamp a command to the limits (logged), or stop")


class SimSection(_Strict):
    setting: str = "in_distribution"
    episodes: int | None = Field(None, ge=1, le=100000, description="the first N scenarios of the setting (default all)")
    max_steps: int | None = Field(None, ge=1, le=100000, description="episode time limit in steps (default the env's 280)")
    image_size: int | None = Field(None, ge=16, le=640, description="render size (default the policy's), as the simulator allows")
    realtime: bool = Field(False, description="pace the loop at the control rate (default: as fast as it runs)")

    @field_validator("setting")
    @classmethod
    def _known(cls, v):
        from ..settings import SETTINGS

        if v not in SETTINGS:
            raise ValueError(f"expected one of {', '.join(SETTINGS)}")
        return v


class RealRig(_Strict):
    kind: Literal["real"] = "real"
    name: str = "rig"
    audio: Annotated[InterfaceAudio | TwoMicsAudio, Field(discriminator="kind")]
    camera: CameraConfig
    arm: ArmConfig
    sync: _SyncModel = Field(default_factory=_SyncModel)
    workspace: Workspace
    limits: Limits = Field(default_factory=Limits)
    startup_timeout_s: float = Field(5.0, gt=0, le=300, description="streams must be live within this long")


class SimRig(_Strict):
    kind: Literal["sim"]
    name: str = "sim"
    sim: SimSection = Field(default_factory=SimSection)
    sync: _SyncModel = Field(default_factory=_SyncModel)
    # None: the simulator's box grown by one maximal step, so the limits never bite where the simulator's own do
    workspace: Workspace | None = None
    limits: Limits = Field(default_factory=lambda: Limits(max_speed=None, max_axis_speed=0.5, max_rotation_speed=None))


Rig = RealRig | SimRig


def _check_sync(rig, where: str) -> None:
    lat = rig.sync.latency
    unknown = sorted(set(lat) - set(STREAMS))
    if unknown:
        raise RigError(f"{where}: sync.latency: unknown stream(s) {unknown}; expected some of {', '.join(STREAMS)}")
    for k, v in lat.items():
        if not (math.isfinite(v) and 0 <= v <= 2.0):
            raise RigError(f"{where}: sync.latency.{k}: expected seconds in [0, 2], got {v!r}")
    if rig.kind == "sim" and any(v for v in lat.values()):
        raise RigError(f"{where}: sync.latency: the simulator's streams have no latency; leave it out of a sim rig")


def _format(exc: ValidationError, where: str) -> str:
    lines = []
    for e in exc.errors():
        # the audio union's tags are not fields: leave them out of the path
        loc = ".".join(str(p) for p in e["loc"] if p not in ("interface", "two_devices"))
        msg = e["msg"]
        if e["type"] in ("extra_forbidden", "unexpected_keyword_argument"):
            msg = "unknown field"
        got = "" if e["type"] in ("missing", "extra_forbidden", "unexpected_keyword_argument") else f" (got {e.get('input')!r})"
        lines.append(f"{where}: {loc or '(top level)'}: {msg}{got}")
    return "\n".join(lines)


def parse_rig(data, where: str = "rig") -> Rig:
    """A rig from a mapping (``where`` names it in messages)."""
    if not isinstance(data, dict):
        raise RigError(f"{where}: a rig file must be a mapping with 'kind: real' or 'kind: sim', got {type(data).__name__}")
    kind = data.get("kind", "real")
    models: dict[str, type[RealRig] | type[SimRig]] = {"real": RealRig, "sim": SimRig}
    model = models.get(kind) if isinstance(kind, str) else None
    if model is None:
        raise RigError(f"{where}: kind: expected 'real' or 'sim', got {kind!r}")
    try:
        rig = model.model_validate(data)
    except ValidationError as exc:
        raise RigError(_format(exc, where)) from None
    _check_sync(rig, where)
    object.__setattr__(rig, "_source", where)
    return rig


def load_rig(path) -> Rig:
    """Read and validate a rig file. Devices are checked when the rig is opened (:func:`.devices.open_rig`)."""
    p = Path(path)
    if not p.is_file():
        raise RigError(f"{p}: no such rig file")
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise RigError(f"{p}: not a text file (not UTF-8: {exc})") from None
    except yaml.YAMLError as exc:
        raise RigError(f"{p}: not valid YAML: {exc}") from None
    from ..specs.models import SpecError, check_structure

    try:  # the spec files' limits: a rig is as small, and an alias bomb would expand in every message
        check_structure(data, str(p))
    except SpecError as exc:
        path, msg = exc.problems[0]
        raise RigError(f"{p}: {path or '(top level)'}: {msg.replace('a spec', 'a rig file')}") from None
    return parse_rig(data, str(p))


def rig_source(rig) -> str:
    """The file a rig came from (for messages)."""
    return getattr(rig, "_source", "rig")


def sync_config(rig) -> SyncConfig:
    """The rig's ``sync`` section as the synchroniser's own dataclass."""
    return SyncConfig(**{f.name: getattr(rig.sync, f.name) for f in dataclasses.fields(SyncConfig)})


def latencies(rig) -> dict[str, float]:
    return {k: float(rig.sync.latency.get(k, 0.0)) for k in STREAMS}


def workspace_box(rig) -> tuple[np.ndarray, np.ndarray]:
    if rig.workspace is not None:
        return np.array(rig.workspace.low, float), np.array(rig.workspace.high, float)
    from ..sim import scene

    margin = 0.05  # more than the simulator's largest step (0.025 m per axis)
    return scene.WORKSPACE_LOW - margin, scene.WORKSPACE_HIGH + margin
