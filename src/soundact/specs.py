"""The spec models: a policy as data, validated before anything is built.

A spec names every component by its registered name and gives its parameters; each component's own
``Params`` model validates them. :func:`load_spec` reads YAML (``yaml.safe_load`` only), applies overlays in
order (profile files, built-in profiles, dicts, ``key.path=value`` strings), validates once and returns a
:class:`PolicySpec` whose component params have every default filled in: the *resolved* spec, which is what
:func:`dump_spec` writes next to every trained model. Every caller composes specs through :func:`load_spec`.

Errors are :class:`SpecError`: they name the file, the field path, what was expected and what was given.
"""

from __future__ import annotations

import copy
import difflib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import yaml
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

from .errors import SoundactError
from .registry import RegistryError, get_params_model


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
    from .registry import registry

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


# -- overlays ---------------------------------------------------------------------------------------
# A spec is composed as: base spec, then each overlay in order, then one validation of the result. An overlay
# is a partial spec (a profile file, a built-in profile name, a dict, or one ``key.path=value`` assignment).
# Components are adjusted by *name* (``components:``, ``replace:``), never by slot, so a profile only touches
# the components it names and a plugin's encoder never receives another encoder's parameters.
_COMPONENT_SLOTS = COMPONENT_SLOTS
_SUFFIX_CHARS = ("@", "+", "-")


class _Problem(Exception):
    def __init__(self, path: str, msg: str):
        super().__init__(msg)
        self.path, self.msg = path, msg


def _deep_merge(base: Any, over: Any, path: str = "") -> Any:
    """``over`` merged into ``base``: mappings key by key, anything else replaced.

    A mapping with integer keys over a list adjusts those elements (``augmentations.0.params.p=1`` builds one).
    """
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for k, v in over.items():
            out[k] = _deep_merge(base[k], v, _join(path, k)) if k in base else copy.deepcopy(v)
        return out
    if isinstance(base, list) and isinstance(over, dict) and over and all(type(k) is int for k in over):
        out_list = list(base)
        for i, v in over.items():
            if not -len(base) <= i < len(base):
                raise _Problem(_join(path, i), f"index {i} is out of range: the list has {len(base)} entries")
            out_list[i] = _deep_merge(base[i], v, _join(path, i))
        return out_list
    return copy.deepcopy(over)


def _join(path: str, key: Any) -> str:
    return f"{path}.{key}" if path else str(key)


def _component_entries(data: dict) -> list[tuple[str, dict]]:
    """(field path, raw component mapping) for every component the raw spec has, augmentations included."""
    out = [(slot, data[slot]) for slot in _COMPONENT_SLOTS if isinstance(data.get(slot), dict)]
    augs = data.get("augmentations")
    if isinstance(augs, list):
        out += [(f"augmentations.{i}", a) for i, a in enumerate(augs) if isinstance(a, dict)]
    return out


def _registered_names() -> set[str]:
    from .registry import KINDS, registry

    return {name for kind in KINDS for name in registry(kind).names()}


def _check_names(names: list[str], where: str, problems: list[tuple[str, str]]) -> None:
    known = _registered_names()
    for name in names:
        if name not in known:
            close = difflib.get_close_matches(str(name), sorted(known), n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            problems.append((f"{where}.{name}", f"no registered component is called {name!r}.{hint}"))


def _mapping(value: Any, path: str, problems: list[tuple[str, str]]) -> dict:
    if isinstance(value, dict):
        return value
    problems.append((path, f"expected a mapping, got {type(value).__name__} ({value!r:.40})"))
    return {}


def apply_profile(data: dict, profile: dict, source: str = "<overlay>") -> dict:
    """Apply one overlay (a partial spec, as a mapping) to a raw spec; returns a new mapping.

    In this order:

    1. ``replace: {old_name: new_name}``: every component named ``old_name`` (in any slot, augmentations
       included) becomes ``new_name`` with default params (``clip_vit: resnet18`` in the CPU profile);
    2. ``components: {name: params}``: params merged into every component of that name, and only those;
    3. ``name_suffix: "@cpu"``: appended to the spec's name;
    4. every other key is a spec field, merged key by key (lists are replaced). A component slot given here is
       an edit of *this* spec's slot: with a different ``name`` it replaces the component, otherwise its fields
       merge; a slot the spec does not have can only be added with a ``name``.

    Problems (an unknown component name, a wrong shape) are a :class:`SpecError` naming ``source``.
    """
    if not isinstance(profile, dict):
        raise SpecError(source, [("", f"an overlay is a mapping, got {type(profile).__name__}")])
    out = copy.deepcopy(data)
    problems: list[tuple[str, str]] = []

    replace = _mapping(profile.get("replace", {}), "replace", problems)
    for old, new in replace.items():
        if not isinstance(new, str):
            problems.append((f"replace.{old}", f"expected the new component's name, got {type(new).__name__}"))
    _check_names([*replace, *(v for v in replace.values() if isinstance(v, str))], "replace", problems)
    components = _mapping(profile.get("components", {}), "components", problems)
    _check_names(list(components), "components", problems)
    for name, params in components.items():
        _mapping(params, f"components.{name}", problems)
    suffix = profile.get("name_suffix")
    if suffix is not None and not isinstance(suffix, str):
        problems.append(("name_suffix", f"expected a string, got {type(suffix).__name__}"))
    name = profile.get("name")
    if isinstance(name, str) and name.startswith(_SUFFIX_CHARS):
        problems.append(("name", f"{name!r} looks like a suffix; to append it to the spec's name write "
                                 f"name_suffix: {name!r}"))
    if "composed_from" in profile:
        problems.append(("composed_from", "recorded by load_spec; an overlay cannot set it"))
    if problems:
        raise SpecError(source, problems)

    try:
        # 1. swaps by name: the old component's params belong to it and go with it
        for _path, comp in _component_entries(out):
            new = replace.get(comp.get("name"))
            if isinstance(new, str) and new != comp.get("name"):
                comp.clear()
                comp.update({"name": new, "params": {}})
        # 2. params by component name
        for path, comp in _component_entries(out):
            params = components.get(comp.get("name"))
            if params:
                comp["params"] = _deep_merge(comp.get("params") or {}, params, f"{path}.params")
        # 3. and 4.
        if suffix:
            out["name"] = f"{out.get('name', 'spec')}{suffix}"
        for key, value in profile.items():
            if key in ("replace", "components", "name_suffix"):
                continue
            if key in _COMPONENT_SLOTS:
                out[key] = _overlay_slot(key, out.get(key), value)
            elif key == "augmentations" and isinstance(value, dict) and not all(type(k) is int for k in value):
                raise _Problem("augmentations", "augmentations are adjusted by name under components: "
                                                "(components: {spatial_noise: {p: 1.0}}); a list replaces them all")
            else:
                out[key] = _deep_merge(out[key], value, key) if key in out else copy.deepcopy(value)
    except _Problem as exc:
        raise SpecError(source, [(exc.path, exc.msg)]) from None
    return out


def _overlay_slot(slot: str, base: Any, over: Any) -> Any:
    if not isinstance(over, dict) or not isinstance(base, dict):
        if isinstance(over, dict) and "name" not in over:
            raise _Problem(slot, f"the spec has no {slot} to adjust; give a name to add one, or adjust a "
                                 f"component by its name under components:")
        return copy.deepcopy(over)  # null removes the slot; a mapping with a name adds one
    if "name" in over and over["name"] != base.get("name"):
        return copy.deepcopy(over)  # another component: the old one's params do not apply to it
    return _deep_merge(base, over, slot)


def parse_assignment(text: str) -> dict:
    """``"training.epochs=3"`` -> ``{"training": {"epochs": 3}}`` (the value read by ``yaml.safe_load``).

    A part made of digits indexes a list: ``augmentations.0.params.p=1.0``.
    """
    key, sep, raw = text.partition("=")
    parts = key.strip().split(".")
    if not sep or not all(p.strip() for p in parts):
        raise SpecError(text, [("", "expected key.path=value, e.g. training.epochs=3")])
    value: Any = load_yaml_text(raw, text, key.strip()) if raw.strip() else None
    check_structure(value, text)
    for part in reversed(parts):
        part = part.strip()
        value = {int(part) if part.isdigit() else part: value}
    return value


def _exists(p: Path) -> bool:
    # Path.exists raises for a name too long or with a NUL byte: such a path is simply not there
    try:
        return p.exists()
    except (OSError, ValueError):
        return False


def read_yaml(path: str | Path) -> dict:
    p = Path(path)
    try:
        is_file = p.is_file()
    except (OSError, ValueError) as exc:
        raise SpecError(str(p)[:200], [("", f"not a usable path: {getattr(exc, 'strerror', None) or exc}")]) from None
    if not is_file:
        raise SpecError(str(p), [("", "file not found" if not _exists(p) else "not a file")])
    try:
        size = p.stat().st_size
        raw = p.read_bytes() if size <= MAX_FILE_BYTES else b""
    except OSError as exc:
        raise SpecError(str(p), [("", f"cannot be read: {exc.strerror or exc}")]) from None
    if size > MAX_FILE_BYTES:
        raise SpecError(str(p), [("", f"{size} bytes is too large for a spec file (at most {MAX_FILE_BYTES}; "
                                      "a spec is a few KB)")])
    try:
        text = raw.decode("utf-8-sig")  # a byte-order mark is allowed, nothing else that is not UTF-8
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise SpecError(str(p), [(f"line {line}", f"not UTF-8 text: byte {raw[exc.start]:#04x} at offset "
                                                  f"{exc.start} (a spec is a UTF-8 YAML file)")]) from None
    data = load_yaml_text(text, str(p))
    if data is None:
        raise SpecError(str(p), [("", "the file is empty")])
    if not isinstance(data, dict):
        raise SpecError(str(p), [("", f"expected a mapping at the top level, got {type(data).__name__}")])
    check_structure(data, str(p))
    return data


def load_yaml_text(text: str, source: str, field: str = "") -> Any:
    """``yaml.safe_load(text)``, every way it can fail a :class:`SpecError` naming ``source`` (and where).

    Besides syntax errors (``YAMLError``), the safe loader raises ``ValueError`` for a bad explicit scalar
    (``!!int abc``, ``!!timestamp 2020-13-45``) and ``RecursionError`` for deep nesting (its composer recurses).
    """
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise SpecError(source, [(_join(field, where) if field and where else field or where,
                                  f"not valid YAML: {getattr(exc, 'problem', None) or exc}")]) from None
    except RecursionError:
        raise SpecError(source, [(field, f"not a spec: nested far deeper than {MAX_DEPTH} levels")]) from None
    except (ValueError, TypeError, OverflowError) as exc:
        raise SpecError(source, [(field, f"not valid YAML: {type(exc).__name__}: {exc}")]) from None


# the Table I specs and the profiles, shipped inside the package (a checkout's specs/ links here)
BUILTIN_SPECS = Path(__file__).resolve().parent / "spec_files"


def builtin_names(profiles: bool = False) -> list[str]:
    folder = BUILTIN_SPECS / "profiles" if profiles else BUILTIN_SPECS
    return sorted(p.stem for p in folder.glob("*.yaml"))


def find_spec_file(ref: str | Path, *, profile: bool = False) -> Path:
    """``ref`` as a path if that file exists, else the built-in spec (or profile) of that name: ``ours``, ``cpu``."""
    p = Path(ref)
    if _exists(p) or p.suffix or p.parent != Path("."):
        return p  # a path: read_yaml says what is wrong with it, if anything
    builtin = (BUILTIN_SPECS / "profiles" if profile else BUILTIN_SPECS) / f"{p.name}.yaml"
    if _exists(builtin) and builtin.is_file():
        return builtin
    kind = "profile" if profile else "spec"
    raise SpecError(str(p), [("", f"file not found, and not a built-in {kind} name "
                                  f"(built-in: {', '.join(builtin_names(profile))})")])


def _builtin_label(path: Path, folder: Path) -> str:
    """A built-in file is recorded by its name (``ours``, ``cpu``), so a resolved spec names no local paths."""
    try:
        if path.resolve().parent == folder.resolve():
            return path.stem
    except OSError:
        pass
    return str(path)


def _flow(data: dict) -> str:
    try:
        return yaml.safe_dump(data, default_flow_style=True, sort_keys=False, width=10**6).strip()
    except yaml.YAMLError:  # a dict overlay holding what YAML cannot write: the label is only a record
        return repr(data)[:200]



def read_overlay(overlay: str | Path | dict) -> tuple[dict, str]:
    """An overlay as (mapping, label): a YAML file, a built-in profile name, a dict or ``key.path=value``."""
    if isinstance(overlay, dict):
        check_structure(overlay, "<overlay>")  # before deepcopy and YAML dumping, which recurse
        return copy.deepcopy(overlay), _flow(overlay)
    if isinstance(overlay, str) and "=" in overlay and not _exists(Path(overlay)):
        return parse_assignment(overlay), overlay
    if isinstance(overlay, (str, Path)):
        path = find_spec_file(overlay, profile=True)
        return read_yaml(path), _builtin_label(path, BUILTIN_SPECS / "profiles")
    raise SpecError(repr(overlay), [("", "an overlay is a YAML file, a built-in profile name, a mapping or "
                                         f"a key.path=value string; got {type(overlay).__name__}")])


def _read_base(spec: str | Path | dict | PolicySpec) -> tuple[dict, str]:
    if isinstance(spec, PolicySpec):
        return spec.model_dump(mode="json"), spec.name
    if isinstance(spec, dict):
        check_structure(spec, "<spec>")
        return copy.deepcopy(spec), f"<{spec.get('name', 'spec')}>"
    if isinstance(spec, (str, Path)):
        path = find_spec_file(spec)
        return read_yaml(path), _builtin_label(path, BUILTIN_SPECS)
    raise SpecError(repr(spec), [("", f"a spec is a YAML file, a built-in spec name or a mapping; "
                                      f"got {type(spec).__name__}")])


def load_spec(spec: str | Path | dict | PolicySpec, *overlays: str | Path | dict, source: str | None = None,
              profile: str | Path | dict | None = None) -> PolicySpec:
    """Compose and resolve a spec: the one way a spec is made from files, names, dicts and flags.

    ``spec`` is a YAML path, a built-in spec name (``ours``), a mapping or a resolved :class:`PolicySpec`. Each
    overlay, applied in order by :func:`apply_profile`, is a YAML path, a built-in profile name (``cpu``,
    ``tiny``), a mapping, or a ``key.path=value`` string (``training.epochs=3``; the value read as YAML). The
    result is validated once, at the end, and records what made it in ``composed_from``. ``profile`` is the
    older spelling of a first overlay. ``source`` replaces the label errors start with.
    """
    if profile is not None:
        overlays = (profile, *overlays)
    data, label = _read_base(spec)
    if not isinstance(data, dict):
        raise SpecError(source or label, [("", f"expected a mapping at the top level, got {type(data).__name__}")])
    history = data.pop("composed_from", None) or []
    if not isinstance(history, list):
        raise SpecError(source or label, [("composed_from", f"expected a list of strings, got {history!r:.40}")])
    # a resolved spec carries its own history; a spec file starts one
    history = [str(h) for h in history] or [label]
    labels = [label]
    for overlay in overlays:
        over, over_label = read_overlay(overlay)
        data = apply_profile(data, over, source=f"{over_label} (overlay on {' + '.join(labels)})")
        labels.append(over_label)
        history.append(over_label)
    data["composed_from"] = history
    return resolve_spec(data, source or " + ".join(labels))


_ABSENT = object()


def _lookup(data: Any, path: str) -> Any:
    """The raw value at a dotted field path, or ``_ABSENT``."""
    for part in path.split(".") if path else []:
        if isinstance(data, dict) and part in data:
            data = data[part]
        elif isinstance(data, list) and part.lstrip("-").isdigit() and -len(data) <= int(part) < len(data):
            data = data[int(part)]
        else:
            return _ABSENT
    return data


def masked_problems(spec: str | Path | dict | PolicySpec, *overlays: str | Path | dict) -> list[tuple[str, str, str]]:
    """The problems of the base spec alone that its overlays hide: ``(field path, problem, what replaced it)``.

    Composing validates only the result, which is right (a profile may fix what it overrides), but a negative
    image size replaced by a profile's is still a mistake in the base file: ``soundact spec show`` prints these
    as notes. ``what replaced it`` is the first overlay that changed the field (or "the overlays" where no
    single one did, e.g. for a problem of the whole spec).
    """
    if not overlays:
        return []
    try:
        load_spec(spec)
        return []
    except SpecError as exc:
        problems = exc.problems
    base, _ = _read_base(spec)
    base.pop("composed_from", None)
    stages, data = [], base
    for overlay in overlays:
        over, label = read_overlay(overlay)
        data = apply_profile(data, over, source=label)
        stages.append((label, data))
    out = []
    for path, msg in problems:
        before = _lookup(base, path)
        by = next((label for label, d in stages if _lookup(d, path) != before), None)
        out.append((path, msg, f"overlay {by}" if by else "the overlays"))
    return out


def same_spec(a: PolicySpec | str | dict, b: PolicySpec | str | dict) -> bool:
    """Whether two resolved specs (models, dumped YAML or mappings) are the same policy and training.

    ``composed_from`` is left out: the same spec reached through other overlays (or from a checkpoint written
    before it was recorded) is the same spec.
    """
    def norm(x: Any) -> Any:
        if isinstance(x, PolicySpec):
            x = dump_spec(x)
        if isinstance(x, str):
            try:
                x = yaml.safe_load(x)
            except yaml.YAMLError:
                return x
        if isinstance(x, dict):
            x = {k: v for k, v in x.items() if k != "composed_from"}
        return x

    return norm(a) == norm(b)


def dump_spec(spec: PolicySpec) -> str:
    """The resolved spec as YAML: enough to rebuild the model."""
    return yaml.safe_dump(spec.model_dump(mode="json"), sort_keys=False)
