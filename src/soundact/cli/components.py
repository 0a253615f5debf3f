"""``soundact components``: what is registered, where it came from, and its parameters."""

from __future__ import annotations

import json

from pydantic import BaseModel

from ..registry import KINDS, RegistryError, registry


def _is_model(ann) -> bool:
    return isinstance(ann, type) and issubclass(ann, BaseModel)


def param_rows(model: type[BaseModel], prefix: str = "") -> list[tuple[str, str, str, str]]:
    """(dotted name, type, default, description) for every field, nested models flattened."""
    rows = []
    for name, info in model.model_fields.items():
        ann = info.annotation
        if _is_model(ann):
            rows += param_rows(ann, f"{prefix}{name}.")
            continue
        default = "(required)" if info.is_required() else repr(info.get_default(call_default_factory=True))
        tname = ann.__name__ if isinstance(ann, type) and not getattr(ann, "__args__", None) else str(ann)
        tname = tname.replace("typing.", "")
        rows.append((f"{prefix}{name}", tname, default, info.description or ""))
    return rows


def describe_all(kinds: list[str]) -> list[dict]:
    out = []
    for kind in kinds:
        reg = registry(kind)
        for r in reg.registrations():
            entry = {"kind": kind, "name": r.name, "origin": r.origin, "target": r.target}
            try:
                cls = reg.get(r.name)
                entry["params"] = [dict(zip(("name", "type", "default", "description"), row))
                                   for row in param_rows(cls.Params)]
                entry["summary"] = ((cls.__doc__ or "").strip().splitlines() or [""])[0]
            except RegistryError as exc:
                entry["error"] = str(exc)
            out.append(entry)
    return out


def run(args) -> int:
    kinds = [args.kind] if args.kind else list(KINDS)
    entries = describe_all(kinds)
    if args.json:
        print(json.dumps(entries, indent=2))
        return 0
    broken = 0
    for kind in kinds:
        print(f"{kind}s  (entry-point group {KINDS[kind]})")
        for e in (e for e in entries if e["kind"] == kind):
            print(f"  {e['name']}  [{e['origin']}]  {e['target']}")
            if "error" in e:
                broken += 1
                print(f"    BROKEN: {e['error']}")
                continue
            if e["summary"]:
                print(f"    {e['summary']}")
            for p in e["params"]:
                desc = f"  -- {p['description']}" if p["description"] else ""
                print(f"      {p['name']}: {p['type']} = {p['default']}{desc}")
        print()
    if broken:
        print(f"{broken} component(s) failed to load; the others are usable.")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("components", help="list registered components and their parameters")
    p.add_argument("--kind", choices=list(KINDS), help="only this kind")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=run)
