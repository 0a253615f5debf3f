"""The spec models (:mod:`soundact.specs` re-exports them): a policy as data, validated before anything is built.

A spec names every component by its registered name and gives its parameters; each component's own
``Params`` model validates them. :func:`load_spec` reads YAML (``yaml.safe_load`` only), applies overlays in
order (profile files, built-in profiles, dicts, ``key.path=value`` strings), validates once and returns a
:class:`PolicySpec` whose component params have every default filled in: the *resolved* spec, which is what
:func:`dump_spec` writes next to every trained model. Every caller composes specs through :func:`load_spec`.

Errors are :class:`SpecError`: they name the file, the field path, what was expected and what was given.
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializationInfo,
    SerializerFunctionWrapHandler,
    ValidationError,
    field_validator,
    model_serializer,
    model_validator,
)

from ..errors import SoundactError
from ..registry import RegistryError, get_params_model


class StrictModel(BaseModel):
    """Unknown fields are errors: a typo must never be silently ignored."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class _Section(StrictModel):
    """A section of the spec itself: NaN and infinity are never one of its rates, lengths or coefficients
    (``.inf`` would pass every ``gt=0``)."""

    model_config = ConfigDict(allow_inf_nan=False)


# Upper bounds of sizes: generous for real use, but a width of 1e13 is refused when the spec is read, with the
# bound in the message, rather than when building it fails or fills the memory. Components bound theirs with them.
MAX_WIDTH = 16384  # feature widths and channel counts
MAX_IMAGE_SIZE = 4096  # pixels
MAX_AUDIO_RATE = 384000  # Hz: the highest rate audio interfaces record at
MAX_AUDIO_SECONDS = 60.0
MAX_AUDIO_CHANNELS = 64
MAX_STEPS = 1024  # observation history, action horizon, state and action dims
MAX_CONTROL_RATE = 1000.0  # Hz
MAX_COUNT = 10**9  # training steps, epochs and intervals
# raw spec data: deeper nesting than this, or more nodes (aliases expanded), is not a spec but an attack or a bug
MAX_DEPTH = 32
MAX_NODES = 100_000
MAX_FILE_BYTES = 1 << 20  # a spec file is a few KB


#: the single-component slots of a policy spec, in the order data flows through them (augmentations are a list)
COMPONENT_SLOTS = ("audio_encoder", "vision_encoder", "memory", "fusion", "head")


class ComponentParams(StrictModel):
    """Base of every component's ``Params`` model."""


class ComponentSpec(StrictModel):
    name: str = Field(description="registered name of the component")
    params: dict[str, Any] = Field(default_factory=dict, description="parameters, validated by the component")


class ObservationSpec(_Section):
    n_obs_steps: int = Field(2, ge=1, le=MAX_STEPS,
                             description="observation steps given to the policy (images and state)")
    image_size: int = Field(224, ge=16, le=MAX_IMAGE_SIZE, description="square image side the encoders see, pixels")
    audio_rate: int = Field(16000, ge=1000, le=MAX_AUDIO_RATE,
                            description="sample rate of the policy's audio window, Hz")
    audio_seconds: float = Field(2.0, gt=0, le=MAX_AUDIO_SECONDS,
                                 description="length of the audio window ending at the current step")
    audio_channels: int = Field(2, ge=1, le=MAX_AUDIO_CHANNELS, description="microphone channels in the recording")
    state_dim: int = Field(4, ge=1, le=MAX_STEPS,
                           description="proprioceptive state per step (end-effector pose, press state)")
    control_rate: float = Field(20.0, gt=0, le=MAX_CONTROL_RATE, description="policy steps per second")

    @property
    def audio_samples(self) -> int:
        return int(round(self.audio_rate * self.audio_seconds))


class ActionSpec(_Section):
    dim: int = Field(3, ge=1, le=MAX_STEPS, description="action dimensions (relative end-effector translation)")
    horizon: int = Field(16, ge=1, le=MAX_STEPS, description="steps of the predicted action trajectory")
    n_action_steps: int = Field(8, ge=1, le=MAX_STEPS, description="steps executed from each predicted chunk")

    @model_validator(mode="after")
    def _steps_fit(self) -> ActionSpec:
        if self.n_action_steps > self.horizon:
            raise ValueError(f"n_action_steps ({self.n_action_steps}) cannot exceed horizon ({self.horizon})")
        return self


class TrainingSpec(_Section):
    batch_size: int = Field(64, ge=1, le=65536)
    epochs: int = Field(50, ge=1, le=MAX_COUNT)
    lr: float = Field(1e-4, gt=0, le=10.0)
    betas: tuple[float, float] = (0.95, 0.999)
    weight_decay: float = Field(1e-6, ge=0)
    warmup_steps: int = Field(500, ge=0, le=MAX_COUNT)
    grad_clip: float = Field(1.0, gt=0)
    ema_power: float = Field(0.75, gt=0)
    ema_max_decay: float = Field(0.9999, ge=0, le=1)
    precision: Literal["auto", "fp32", "bf16"] = Field(
        "auto", description="auto: bf16 where the device runs it natively (CUDA bf16, CPU AMX/AVX512-BF16), else fp32"
    )
    # torch, NumPy and the epoch permutation (seed * 100003 + epoch) all take a seed of this range
    seed: int = Field(0, ge=0, le=2**32 - 1)
    checkpoint_every: int = Field(500, ge=1, le=MAX_COUNT, description="optimizer steps between checkpoints")
    val_episodes: Literal["auto"] | int = Field(
        "auto", description="episodes held out for a validation loss (spread over the dataset); 0: none; "
                            "auto: 3 when the dataset has at least 10 episodes, else none"
    )
    val_every: int = Field(100, ge=1, le=MAX_COUNT, description="optimizer steps between validation losses")

    @field_validator("betas")
    @classmethod
    def _betas_in_range(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not all(0 <= b < 1 for b in v):
            raise ValueError(f"Adam's betas must be in [0, 1), got {list(v)}")
        return v

    @field_validator("val_episodes", mode="before")
    @classmethod
    def _val_episodes_count(cls, v: Any) -> Any:
        if v != "auto" and (isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_COUNT):
            raise ValueError(f"must be 'auto' or an int in [0, {MAX_COUNT}], got {v!r}")
        return v


class PolicySpec(StrictModel):
    name: str = Field(description="a name for this configuration (letters, digits and . _ - @ +: it names the run folder)")
    description: str = ""
    width: int = Field(768, ge=8, le=MAX_WIDTH,
                       description="feature width of every modality token and of the fused vector")
    observation: ObservationSpec = Field(default_factory=ObservationSpec)
    action: ActionSpec = Field(default_factory=ActionSpec)
    audio_encoder: ComponentSpec | None = None
    vision_encoder: ComponentSpec | None = None
    memory: ComponentSpec | None = Field(
        None, description="an audio memory between the encoders and the fusion (soundact.memory); none: the paper's"
    )
    fusion: ComponentSpec
    head: ComponentSpec
    augmentations: list[ComponentSpec] = Field(default_factory=list)
    training: TrainingSpec = Field(default_factory=TrainingSpec)
    composed_from: list[str] = Field(
        default_factory=list, description="the spec and overlays that made this resolved spec, in order (a record)"
    )

    def __eq__(self, other: object) -> bool:
        # composed_from is a record of how, not part of what: the same policy reached another way is equal
        if not isinstance(other, PolicySpec):
            return NotImplemented
        return self.model_dump(exclude={"composed_from"}) == other.model_dump(exclude={"composed_from"})

    __hash__ = None  # type: ignore[assignment]  # mutable, like every pydantic model

    @model_serializer(mode="wrap")
    def _without_an_empty_memory(self, handler: SerializerFunctionWrapHandler, info: SerializationInfo) -> Any:
        # a spec without a memory serialises as specs did before memories existed, so every resolved spec, run and
        # checkpoint made from it reads the same text
        data = handler(self)
        if isinstance(data, dict) and data.get("memory", 0) is None:
            data.pop("memory")
        return data

    @field_validator("name")
    @classmethod
    def _name_is_a_folder_name(cls, v: str) -> str:
        # the name becomes runs/<name>: a separator or '..' would write the run outside the output folder
        if not v or v.strip(".") == "" or not all(c.isascii() and (c.isalnum() or c in "._-@+") for c in v):
            raise ValueError("must be letters, digits and . _ - @ + only, and not only dots (it names the run folder)")
        return v

    @model_validator(mode="after")
    def _has_a_sense(self) -> PolicySpec:
        if self.audio_encoder is None and self.vision_encoder is None:
            raise ValueError("a policy needs at least one of audio_encoder and vision_encoder")
        return self

    def components(self) -> list[tuple[str, str, ComponentSpec]]:
        """(kind, field path, spec) for every component slot that is set."""
        out: list[tuple[str, str, ComponentSpec]] = []
        for kind in COMPONENT_SLOTS:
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


def explain_error(err: Mapping[str, Any], model: type[BaseModel], prefix: str) -> tuple[str, str]:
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


def component_failure(kind: str, name: str, cls: Any, doing: str, exc: BaseException) -> str:
    """The message for a component whose own code raised something other than the ``ValueError`` the contract
    asks for: a bug in that component, reported against its slot so that it breaks only itself."""
    from ..registry import registry

    origin = next((r.origin for r in registry(kind).registrations() if r.name == name), "unknown origin")
    who = f"{getattr(cls, '__module__', '?')}.{getattr(cls, '__qualname__', cls)}"
    return (f"{kind} {name!r} ({who}, {origin}) raised {type(exc).__name__} while {doing}: {exc} "
            "(a bug in that component: invalid input should be a ValueError naming the field)")


def validate_params(kind: str, cs: ComponentSpec, path: str) -> tuple[BaseModel | None, list[tuple[str, str]]]:
    """Validate a component's params with its own model. Returns (params, problems).

    Whatever the component's validators raise is a problem of its slot, never an exception: pydantic turns
    ``ValueError`` into a field error; anything else (a ``TypeError`` from a plugin's validator) is named with
    the plugin's class, so one broken plugin cannot stop a batch of specs.
    """
    try:
        model = get_params_model(kind, cs.name)  # without importing the component where its distribution allows
    except RegistryError as exc:
        return None, [(f"{path}.name", str(exc))]
    try:
        params = model.model_validate(cs.params)
        params.model_dump(mode="json")  # what resolve_spec writes back: a field that cannot be written is a problem now
        return params, []
    except ValidationError as exc:
        return None, [explain_error(e, model, f"{path}.params") for e in exc.errors()]
    except Exception as exc:  # noqa: BLE001 - a component's own bug, reported against its slot
        return None, [(f"{path}.params", component_failure(kind, cs.name, model, "validating its params", exc))]


def _join(path: str, key: Any) -> str:
    return f"{path}.{key}" if path else str(key)


def _component_entries(data: dict) -> list[tuple[str, dict]]:
    """(field path, raw component mapping) for every component the raw spec has, augmentations included."""
    out = [(slot, data[slot]) for slot in COMPONENT_SLOTS if isinstance(data.get(slot), dict)]
    augs = data.get("augmentations")
    if isinstance(augs, list):
        out += [(f"augmentations.{i}", a) for i, a in enumerate(augs) if isinstance(a, dict)]
    return out


def check_structure(data: Any, source: str) -> None:
    """Refuse raw spec data nested deeper than :data:`MAX_DEPTH` or holding more than :data:`MAX_NODES` values.

    A spec is a few levels deep and a few hundred values; YAML aliases can make a small file expand
    exponentially (or refer to itself), and deep nesting overflows the recursion of every later step. The walk
    is iterative and stops at the limits, so it cannot itself overflow or hang.
    """
    stack: list[tuple[Any, int, str]] = [(data, 0, "")]
    nodes = 0
    while stack:
        x, depth, path = stack.pop()
        nodes += 1
        if nodes > MAX_NODES:
            raise SpecError(source, [("", f"too large: more than {MAX_NODES} values (YAML aliases expanded); "
                                          "a spec holds a few hundred")])
        if isinstance(x, dict):
            children = [(_join(path, k), v) for k, v in x.items()]
        elif isinstance(x, (list, tuple)):
            children = [(_join(path, i), v) for i, v in enumerate(x)]
        else:
            continue
        if children and depth >= MAX_DEPTH:
            shown = path if len(path) <= 80 else path[:77] + "..."
            raise SpecError(source, [(shown, f"nested deeper than {MAX_DEPTH} levels (or a YAML alias refers to "
                                             "itself); a spec is a few levels deep")])
        stack.extend((v, depth + 1, p) for p, v in children)


def _raw_component_problems(data: dict) -> list[tuple[str, str]]:
    """Params problems of the components whose name and params are well-formed in raw data whose structure
    failed: all problems of a file are reported at once, the structural ones and the params ones."""
    problems: list[tuple[str, str]] = []
    for path, comp in _component_entries(data):
        name, params = comp.get("name"), comp.get("params", {})
        if not isinstance(name, str) or not isinstance(params, dict):
            continue  # the structural errors already name this slot
        kind = "augmentation" if path.startswith("augmentations.") else path
        problems += validate_params(kind, ComponentSpec.model_construct(name=name, params=params), path)[1]
    return problems


def resolve_spec(data: dict, source: str = "<spec>") -> PolicySpec:
    """Validate a spec given as a plain dict; fill every component's defaults. Every problem is reported at
    once: a structural one (a wrong field, a bad size) does not hide the component params' problems."""
    if not isinstance(data, dict):
        raise SpecError(source, [("", f"expected a mapping at the top level, got {type(data).__name__}")])
    check_structure(data, source)
    try:
        spec = PolicySpec.model_validate(data)
    except ValidationError as exc:
        problems = [explain_error(e, PolicySpec, "") for e in exc.errors()]
        raise SpecError(source, problems + _raw_component_problems(data)) from None
    problems = []
    resolved = spec.model_dump()
    for kind, path, cs in spec.components():
        params, errs = validate_params(kind, cs, path)
        problems += errs
        if params is not None:
            target: Any = resolved  # a dict, or a list where a part is an index
            parts = path.split(".")
            for p in parts:
                target = target[int(p)] if p.isdigit() else target[p]
            target["params"] = params.model_dump(mode="json")
    if problems:
        raise SpecError(source, problems)
    return PolicySpec.model_validate(resolved)
