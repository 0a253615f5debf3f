"""``soundact spec validate|show``: check spec files; print the fully resolved form."""

from __future__ import annotations

import sys

from ..specs import SpecError, dump_spec, load_spec
from .train import add_overlay_arguments, overlays_from_args


def validate(args) -> int:
    failures = 0
    overlays = overlays_from_args(args)
    for path in args.files:
        try:
            spec = load_spec(path, *overlays)
        except SpecError as exc:
            failures += 1
            print(exc, file=sys.stderr)
            continue
        if args.build:
            from ..policy import SoundActPolicy

            try:
                n = sum(p.numel() for p in SoundActPolicy(spec).parameters())
            except SpecError as exc:
                failures += 1
                print(f"{path}: builds badly:\n{exc}", file=sys.stderr)
                continue
            print(f"ok  {path}  ({spec.name}, {n / 1e6:.1f} M parameters)")
        else:
            print(f"ok  {path}  ({spec.name})")
    if failures:
        print(f"{failures} of {len(args.files)} spec file(s) invalid", file=sys.stderr)
    return 1 if failures else 0


def show(args) -> int:
    print(dump_spec(load_spec(args.file, *overlays_from_args(args))), end="")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("spec", help="validate or show policy specs")
    s = p.add_subparsers(dest="spec_command", required=True)
    v = s.add_parser("validate", help="check spec files (every component and parameter)")
    v.add_argument("files", nargs="+")
    add_overlay_arguments(v)
    v.add_argument("--build", action="store_true", help="also build each model (slower)")
    v.set_defaults(func=validate)
    sh = s.add_parser("show", help="print the fully resolved spec, every default filled in")
    sh.add_argument("file")
    add_overlay_arguments(sh)
    sh.set_defaults(func=show)
