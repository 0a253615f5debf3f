"""Composing a spec: a base spec and overlays (profiles, dicts, ``key.path=value``), read from YAML and validated
once by :func:`load_spec`; the resolved spec dumped and compared.

:mod:`.models` holds the models and their validation; :mod:`soundact.specs` re-exports both, so callers import
from there.
"""

from __future__ import annotations

import copy
import difflib
from pathlib import Path
from typing import Any

import yaml

from .models import (
    COMPONENT_SLOTS,
    MAX_DEPTH,
    MAX_FILE_BYTES,
    PolicySpec,
    SpecError,
    _component_entries,
    _join,
    check_structure,
    resolve_spec,
)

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


def _registered_names() -> set[str]:
    from ..registry import KINDS, registry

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

    (Long mostly for this docstring, the overlay language's reference.)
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
BUILTIN_SPECS = Path(__file__).resolve().parent.parent / "spec_files"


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
