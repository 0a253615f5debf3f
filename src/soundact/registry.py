"""One registry per component kind, filled from entry points.

Every component, built-in or third-party, is found the same way: a distribution declares an entry point
in one of the groups of :data:`KINDS` (``name = "package.module:Class"``). Nothing is imported until a
component is asked for by name, so a plugin that fails to import only breaks itself. Tests (and
notebooks) can inject components without installing a package through :meth:`Registry.register` or
the :meth:`Registry.injected` context manager.

A component is a class with a ``Params`` attribute: a pydantic model (``extra="forbid"``) of its
parameters. The spec layer validates a component's parameters with that model.

Components import torch, so a distribution may also declare where its ``Params`` model lives, in the group of its
kind with ``.params`` appended (``soundact.audio_encoders.params``), under the same name, pointing at a module that
imports no torch. Reading and validating a spec then imports only those (``soundact spec validate`` runs without
torch). The declaration is optional: without one the component itself is imported for its ``Params``. It must
come from the component's own distribution, and once the component is imported, its ``Params`` must be that same
model: either mismatch is an error, so one name never has two parameter models.
"""

from __future__ import annotations

import contextlib
import difflib
import importlib
import importlib.metadata as metadata
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel

from .errors import SoundactError

#: component kind -> entry-point group
KINDS: dict[str, str] = {
    "audio_encoder": "soundact.audio_encoders",
    "vision_encoder": "soundact.vision_encoders",
    "fusion": "soundact.fusions",
    "head": "soundact.heads",
    "augmentation": "soundact.augmentations",
    "memory": "soundact.memories",
}


class RegistryError(SoundactError, LookupError):
    """Base class of every registry failure."""


class UnknownComponentError(RegistryError):
    pass


class ComponentConflictError(RegistryError):
    pass


class ComponentImportError(RegistryError):
    pass


@dataclass(frozen=True)
class Registration:
    """Where a component's name points, before anything is imported."""

    kind: str
    name: str
    target: str  # "module:attr" or a repr of an injected object
    origin: str  # "distribution==version", or who injected it
    loader: Callable[[], Any] = field(compare=False, repr=False)


def _distribution_label(ep: metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return "<unknown distribution>"
    return f"{dist.metadata['Name']}=={dist.version}"


def _import_target(target: str) -> Any:
    module_name, _, attr = target.partition(":")
    obj = importlib.import_module(module_name)
    for part in filter(None, attr.split(".")):
        obj = getattr(obj, part)
    return obj


def _discover(kind: str, group: str) -> dict[str, list[Registration]]:
    found: dict[str, list[Registration]] = {}
    for ep in metadata.entry_points(group=group):
        reg = Registration(kind, ep.name, ep.value, _distribution_label(ep), ep.load)
        claims = found.setdefault(ep.name, [])
        # the same distribution seen twice on sys.path (editable + site) is one claim
        if not any(c.target == reg.target and c.origin == reg.origin for c in claims):
            claims.append(reg)
    return found


def _is_params_model(obj: Any) -> bool:
    return isinstance(obj, type) and issubclass(obj, BaseModel)


class Registry:
    """The components of one kind. Lookups are lazy and cached; conflicts are errors."""

    def __init__(self, kind: str, group: str):
        self.kind = kind
        self.group = group
        self.params_group = f"{group}.params"
        self._discovered: dict[str, list[Registration]] | None = None
        self._discovered_params: dict[str, list[Registration]] | None = None
        self._injected: dict[str, Registration] = {}
        self._loaded: dict[str, type] = {}
        self._loaded_params: dict[str, type[BaseModel]] = {}

    # -- discovery -------------------------------------------------------------------------------
    def _entry_points(self) -> dict[str, list[Registration]]:
        if self._discovered is None:
            self._discovered = _discover(self.kind, self.group)
        return self._discovered

    def _params_entry_points(self) -> dict[str, list[Registration]]:
        if self._discovered_params is None:
            self._discovered_params = _discover(self.kind, self.params_group)
        return self._discovered_params

    def refresh(self) -> None:
        """Forget discovered entry points (after installing a plugin in a running process)."""
        self._discovered = None
        self._discovered_params = None
        self._loaded.clear()
        self._loaded_params.clear()

    def _claims(self, name: str) -> list[Registration]:
        if name in self._injected:  # an injection deliberately shadows installed components
            return [self._injected[name]]
        return self._entry_points().get(name, [])

    # -- public view -------------------------------------------------------------------------------
    def names(self) -> list[str]:
        return sorted(set(self._entry_points()) | set(self._injected))

    def registrations(self) -> list[Registration]:
        out: list[Registration] = []
        for name in self.names():
            out.extend(self._claims(name))
        return out

    def __contains__(self, name: str) -> bool:
        return bool(self._claims(name))

    def _claim(self, name: str) -> Registration:
        """The one registration of ``name``; unknown names and names claimed twice are errors."""
        claims = self._claims(name)
        if not claims:
            known = self.names()
            close = difflib.get_close_matches(name, known, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise UnknownComponentError(
                f"unknown {self.kind} {name!r}.{hint} Known {self.kind}s: {', '.join(known) or '(none)'}. "
                f"Third-party components register under the entry-point group {self.group!r}."
            )
        if len(claims) > 1:
            who = "; ".join(f"{c.origin} -> {c.target}" for c in claims)
            raise ComponentConflictError(
                f"{self.kind} {name!r} is claimed by more than one distribution: {who}. "
                "Uninstall one of them, or register one under another name."
            )
        return claims[0]

    def get(self, name: str) -> type[Any]:  # type[Any]: a component's own attributes (Params, ...) are known
        """The component class registered as ``name``."""
        if name in self._loaded:
            return self._loaded[name]
        reg = self._claim(name)
        try:
            obj = reg.loader()
        except Exception as exc:  # a broken plugin must not take the others down
            raise ComponentImportError(
                f"{self.kind} {name!r} ({reg.origin} -> {reg.target}) failed to import: "
                f"{type(exc).__name__}: {exc}"
            ) from exc
        params: Any = getattr(obj, "Params", None)
        if not _is_params_model(params):
            raise ComponentImportError(
                f"{self.kind} {name!r} ({reg.origin} -> {reg.target}) is not a soundact component: "
                "it needs a `Params` attribute that is a pydantic model of its parameters."
            )
        declared = self._declared_params(name, reg)
        if declared is not None and declared is not params:
            raise ComponentImportError(
                f"{self.kind} {name!r} ({reg.origin}): its entry point in {self.params_group!r} names "
                f"{declared.__module__}.{declared.__qualname__}, but the component's Params is "
                f"{params.__module__}.{params.__qualname__}; they must be the same model."
            )
        self._loaded[name] = obj
        return obj

    def params(self, name: str) -> type[BaseModel]:
        """The ``Params`` model of ``name``: from the distribution's params entry point where it declares one (no
        component code, hence no torch, is imported), else from the component itself."""
        if name in self._loaded:
            return self.get(name).Params
        reg = self._claim(name)
        declared = self._declared_params(name, reg)
        return declared if declared is not None else self.get(name).Params

    def _declared_params(self, name: str, reg: Registration) -> type[BaseModel] | None:
        """The model the params entry point of ``name`` names, loaded; ``None`` if there is none (or ``name`` is
        injected, whose object is at hand)."""
        if name in self._injected:
            return None
        if name in self._loaded_params:
            return self._loaded_params[name]
        declared = self._params_entry_points().get(name, [])
        if not declared:
            return None
        foreign = [d for d in declared if d.origin != reg.origin]
        if foreign or len(declared) > 1:
            who = "; ".join(f"{d.origin} -> {d.target}" for d in declared)
            raise ComponentConflictError(
                f"{self.kind} {name!r} is registered by {reg.origin}, but params for it are declared in "
                f"{self.params_group!r} by: {who}. A component's params entry point must come from its own "
                "distribution, once."
            )
        params_reg = declared[0]
        try:
            model = params_reg.loader()
        except Exception as exc:
            raise ComponentImportError(
                f"{self.kind} {name!r}: its params ({params_reg.origin} -> {params_reg.target}) failed to import: "
                f"{type(exc).__name__}: {exc}"
            ) from exc
        if not _is_params_model(model):
            raise ComponentImportError(
                f"{self.kind} {name!r}: its params entry point ({params_reg.origin} -> {params_reg.target}) does "
                "not name a pydantic model."
            )
        self._loaded_params[name] = model
        return model

    def try_load_all(self) -> dict[str, type | Exception]:
        """Load every component; failures are returned (and warned about), never raised."""
        out: dict[str, type | Exception] = {}
        for name in self.names():
            try:
                out[name] = self.get(name)
            except RegistryError as exc:
                warnings.warn(str(exc), RuntimeWarning, stacklevel=2)
                out[name] = exc
        return out

    # -- injection (tests, notebooks) ---------------------------------------------------------------
    def register(self, name: str, obj: Any, origin: str = "injected") -> None:
        target = obj if isinstance(obj, str) else f"{getattr(obj, '__module__', '?')}:{getattr(obj, '__qualname__', obj)}"
        loader = (lambda: _import_target(obj)) if isinstance(obj, str) else (lambda: obj)
        self._injected[name] = Registration(self.kind, name, target, origin, loader)
        self._loaded.pop(name, None)

    def unregister(self, name: str) -> None:
        self._injected.pop(name, None)
        self._loaded.pop(name, None)

    @contextlib.contextmanager
    def injected(self, name: str, obj: Any, origin: str = "injected") -> Iterator[None]:
        previous = self._injected.get(name)
        self.register(name, obj, origin)
        try:
            yield
        finally:
            self.unregister(name)
            if previous is not None:
                self._injected[name] = previous


REGISTRIES: dict[str, Registry] = {kind: Registry(kind, group) for kind, group in KINDS.items()}


def registry(kind: str) -> Registry:
    try:
        return REGISTRIES[kind]
    except KeyError:
        raise RegistryError(f"unknown component kind {kind!r}; kinds: {', '.join(KINDS)}") from None


def get_component(kind: str, name: str) -> type[Any]:
    return registry(kind).get(name)


def get_params_model(kind: str, name: str) -> type[BaseModel]:
    """The parameter model of a component, imported without the component where its distribution declares it."""
    return registry(kind).params(name)
