"""The spec models: a policy as data, validated before anything is built.

A spec names every component by its registered name and gives its parameters; each component's own
``Params`` model validates them. :func:`load_spec` reads YAML (``yaml.safe_load`` only), overlays an
optional profile, validates and returns a :class:`PolicySpec` whose component params have every default
filled in: the *resolved* spec, which is what :func:`dump_spec` writes next to every trained model.

Errors are :class:`SpecError`: they name the file, the field path, what was expected and what was given.
"""

from __future__ import annotations

import copy
import difflib
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .errors import SoundactError
from .registry import RegistryError, get_component


class StrictModel(BaseModel):
    """Unknown fields are errors: a typo must never be silently ignored."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class ComponentParams(StrictModel):
    """Base of every component's ``Params`` model."""


class ComponentSpec(StrictModel):
    name: str = Field(description="registered name of the component")
    params: dict[str, Any] = Field(default_factory=dict, description="parameters, validated by the component")


class ObservationSpec(StrictModel):
    n_obs_steps: int = Field(2, ge=1, description="observation steps given to the policy (images and state)")
    image_size: int = Field(224, ge=16, description="square image side the encoders see, pixels")
    audio_rate: int = Field(16000, ge=1000, description="sample rate of the policy's audio window, Hz")
    audio_seconds: float = Field(2.0, gt=0, description="length of the audio window ending at the current step")
    audio_channels: int = Field(2, ge=1, description="microphone channels in the recording")
    state_dim: int = Field(4, ge=1, description="proprioceptive state per step (end-effector pose, press state)")
    control_rate: float = Field(20.0, gt=0, description="policy steps per second")

    @property
    def audio_samples(self) -> int:
        return int(round(self.audio_rate * self.audio_seconds))


class ActionSpec(StrictModel):
    dim: int = Field(3, ge=1, description="action dimensions (relative end-effector translation)")
    horizon: int = Field(16, ge=1, description="steps of the predicted action trajectory")
    n_action_steps: int = Field(8, ge=1, description="steps executed from each predicted chunk")

    @model_validator(mode="after")
    def _steps_fit(self) -> "ActionSpec":
        if self.n_action_steps > self.horizon:
            raise ValueError(f"n_action_steps ({self.n_action_steps}) cannot exceed horizon ({self.horizon})")
        return self


class TrainingSpec(StrictModel):
    batch_size: int = Field(64, ge=1)
    epochs: int = Field(50, ge=1)
    lr: float = Field(1e-4, gt=0)
    betas: tuple[float, float] = (0.95, 0.999)
    weight_decay: float = Field(1e-6, ge=0)
    warmup_steps: int = Field(500, ge=0)
    grad_clip: float = Field(1.0, gt=0)
    ema_power: float = Field(0.75, gt=0)
    ema_max_decay: float = Field(0.9999, ge=0, le=1)
    precision: Literal["auto", "fp32", "bf16"] = Field(
        "auto", description="auto: bf16 where the device runs it natively (CUDA bf16, CPU AMX/AVX512-BF16), else fp32"
    )
    seed: int = 0
    checkpoint_every: int = Field(500, ge=1, description="optimizer steps between checkpoints")


class PolicySpec(StrictModel):
    name: str = Field(description="a name for this configuration (letters, digits and . _ - @ +: it names the run folder)")
    description: str = ""
    width: int = Field(768, ge=8, description="feature width of every modality token and of the fused vector")
    observation: ObservationSpec = Field(default_factory=ObservationSpec)
    action: ActionSpec = Field(default_factory=ActionSpec)
    audio_encoder: ComponentSpec | None = None
    vision_encoder: ComponentSpec | None = None
    fusion: ComponentSpec
    head: ComponentSpec
    augmentations: list[ComponentSpec] = Field(default_factory=list)
    training: TrainingSpec = Field(default_factory=TrainingSpec)

    @field_validator("name")
    @classmethod
    def _name_is_a_folder_name(cls, v: str) -> str:
        # the name becomes runs/<name>: a separator or '..' would write the run outside the output folder
        if not v or v.strip(".") == "" or not all(c.isascii() and (c.isalnum() or c in "._-@+") for c in v):
            raise ValueError("must be letters, digits and . _ - @ + only, and not only dots (it names the run folder)")
        return v

    @model_validator(mode="after")
    def _has_a_sense(self) -> "PolicySpec":
        if self.audio_encoder is None and self.vision_encoder is None:
            raise ValueError("a policy needs at least one of audio_encoder and vision_encoder")
        return self

    def components(self) -> list[tuple[str, str, ComponentSpec]]:
        """(kind, field path, spec) for every component slot that is set."""
        out: list[tuple[str, str, ComponentSpec]] = []
        for kind in ("audio_encoder", "vision_encoder", "fusion", "head"):
            cs = getattr(self, kind)
            if cs is not None:
                out.append((kind, kind, cs))
        out.extend(("augmentation", f"augmentations.{i}", cs) for i, cs in enumerate(self.augmentations))
        return out


# ---------------------------------------------------------------------------------------------------
class SpecError(SoundactError, ValueError):
    """A spec that cannot be used. ``problems`` is a list of (field path, message)."""

    def __init__(self, source: str, problems: list[tuple[str, str]]):
        self.source = source
        self.problems = problems
        lines = [f"{source}: invalid spec ({len(problems)} problem{'s' * (len(problems) != 1)})"]
        lines += [f"  {path or '<top level>'}: {msg}" for path, msg in problems]
        super().__init__("\n".join(lines))


def _field_names(model: type[BaseModel]) -> list[str]:
    return list(model.model_fields)


def _walk_model(model: type[BaseModel], loc: tuple) -> type[BaseModel] | None:
    """The pydantic model that owns the field at ``loc`` (to list what fields would be valid)."""
    current: Any = model
    for part in loc:
        if not (isinstance(current, type) and issubclass(current, BaseModel)):
            return None
        if isinstance(part, int):
            continue
        info = current.model_fields.get(part)
        if info is None:
            return current
        ann = info.annotation
        # unwrap Optional[...] and list[...]
        for arg in getattr(ann, "__args__", ()) or ():
            if isinstance(arg, type) and issubclass(arg, BaseModel):
                ann = arg
        current = ann
    return current if isinstance(current, type) and issubclass(current, BaseModel) else None


def explain_error(err: dict, model: type[BaseModel], prefix: str) -> tuple[str, str]:
    loc = tuple(err["loc"])
    path = ".".join(str(p) for p in (prefix.split(".") if prefix else []) + list(loc))
    if err["type"] == "extra_forbidden":
        owner = _walk_model(model, loc[:-1])
        known = _field_names(owner) if owner else []
        close = difflib.get_close_matches(str(loc[-1]), known, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        return path, f"unknown field.{hint} Expected one of: {', '.join(known)}"
    if err["type"] == "missing":
        return path, "required field is missing"
    given = err.get("input")
    given_s = repr(given)
    if len(given_s) > 60:
        given_s = given_s[:57] + "..."
    return path, f"{err['msg']} (got {given_s})"


def validate_params(kind: str, cs: ComponentSpec, path: str) -> tuple[BaseModel | None, list[tuple[str, str]]]:
    """Validate a component's params with its own model. Returns (params, problems)."""
    try:
        cls = get_component(kind, cs.name)
    except RegistryError as exc:
        return None, [(f"{path}.name", str(exc))]
    try:
        return cls.Params.model_validate(cs.params), []
    except ValidationError as exc:
        return None, [explain_error(e, cls.Params, f"{path}.params") for e in exc.errors()]


def resolve_spec(data: dict, source: str = "<spec>") -> PolicySpec:
    """Validate a spec given as a plain dict; fill every component's defaults."""
    if not isinstance(data, dict):
        raise SpecError(source, [("", f"expected a mapping at the top level, got {type(data).__name__}")])
    try:
        spec = PolicySpec.model_validate(data)
    except ValidationError as exc:
        raise SpecError(source, [explain_error(e, PolicySpec, "") for e in exc.errors()]) from None
    problems: list[tuple[str, str]] = []
    resolved = spec.model_dump()
    for kind, path, cs in spec.components():
        params, errs = validate_params(kind, cs, path)
        problems += errs
        if params is not None:
            target = resolved
            parts = path.split(".")
            for p in parts:
                target = target[int(p)] if p.isdigit() else target[p]
            target["params"] = params.model_dump(mode="json")
    if problems:
        raise SpecError(source, problems)
    return PolicySpec.model_validate(resolved)


# -- profiles ---------------------------------------------------------------------------------------
_COMPONENT_SLOTS = ("audio_encoder", "vision_encoder", "fusion", "head")


def _deep_merge(base: Any, over: Any) -> Any:
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for k, v in over.items():
            out[k] = _deep_merge(base[k], v) if k in base else copy.deepcopy(v)
        return out
    return copy.deepcopy(over)


def _overlay_component(base: dict, over: dict) -> dict:
    # a profile that names a component replaces it; one that gives only params adjusts it
    if "name" in over and over["name"] != base.get("name"):
        return copy.deepcopy(over)
    return _deep_merge(base, over)


def apply_profile(data: dict, profile: dict) -> dict:
    """Overlay a profile on a raw spec.

    Sections and fields merge key by key. A component slot is only touched where the spec has it, so a
    profile for "small backbones" never gives a vision-only spec an audio encoder. ``augmentations``
    entries are adjusted by component name (``augmentations: {spatial_noise: {p: 1.0}}``).
    """
    out = copy.deepcopy(data)
    for key, value in profile.items():
        if key in _COMPONENT_SLOTS:
            if out.get(key) is not None and isinstance(value, dict):
                out[key] = _overlay_component(out[key], value)
        elif key == "augmentations":
            if not isinstance(value, dict):
                raise SpecError("<profile>", [("augmentations", "a profile adjusts augmentations by name: a mapping")])
            for aug in out.get("augmentations") or []:
                if isinstance(aug, dict) and aug.get("name") in value:
                    aug["params"] = _deep_merge(aug.get("params") or {}, value[aug["name"]])
        elif key == "name":
            out["name"] = f"{out.get('name', 'spec')}{value}" if str(value).startswith(("-", "+", "@")) else value
        else:
            out[key] = _deep_merge(out[key], value) if key in out else copy.deepcopy(value)
    return out


def read_yaml(path: str | Path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise SpecError(str(p), [("", "file not found" if not p.exists() else "not a file")])
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise SpecError(str(p), [(where, f"not valid YAML: {getattr(exc, 'problem', exc)}")]) from None
    if data is None:
        raise SpecError(str(p), [("", "the file is empty")])
    if not isinstance(data, dict):
        raise SpecError(str(p), [("", f"expected a mapping at the top level, got {type(data).__name__}")])
    return data


# the Table I specs and the profiles, shipped inside the package (a checkout's specs/ links here)
BUILTIN_SPECS = Path(__file__).resolve().parent / "spec_files"


def builtin_names(profiles: bool = False) -> list[str]:
    folder = BUILTIN_SPECS / "profiles" if profiles else BUILTIN_SPECS
    return sorted(p.stem for p in folder.glob("*.yaml"))


def find_spec_file(ref: str | Path, *, profile: bool = False) -> Path:
    """``ref`` as a path if that file exists, else the built-in spec (or profile) of that name: ``ours``, ``cpu``."""
    p = Path(ref)
    if p.exists() or p.suffix or p.parent != Path("."):
        return p  # a path: read_yaml says what is wrong with it, if anything
    builtin = (BUILTIN_SPECS / "profiles" if profile else BUILTIN_SPECS) / f"{p.name}.yaml"
    if builtin.is_file():
        return builtin
    kind = "profile" if profile else "spec"
    raise SpecError(str(p), [("", f"file not found, and not a built-in {kind} name "
                                  f"(built-in: {', '.join(builtin_names(profile))})")])


def load_spec(path: str | Path, profile: str | Path | None = None) -> PolicySpec:
    """Read, overlay ``profile`` and resolve a spec. Each is a YAML path or a built-in name (``ours``, ``cpu``)."""
    path = find_spec_file(path)
    data = read_yaml(path)
    source = str(path)
    if profile is not None:
        profile = find_spec_file(profile, profile=True)
        data = apply_profile(data, read_yaml(profile))
        source = f"{path} (with profile {profile})"
    return resolve_spec(data, source)


def dump_spec(spec: PolicySpec) -> str:
    """The resolved spec as YAML: enough to rebuild the model."""
    return yaml.safe_dump(spec.model_dump(mode="json"), sort_keys=False)
