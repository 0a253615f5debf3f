"""``soundact spec validate|show``: check spec files; print the fully resolved form."""

from __future__ import annotations

import sys
import traceback

from ..errors import SoundactError
from ..specs import dump_spec, load_spec, masked_problems
from .train import add_overlay_arguments, overlays_from_args


def _check_one(path: str, overlays: list[str], build: bool) -> str:
    """The ``ok`` line for one file; raises what is wrong with it."""
    spec = load_spec(path, *overlays)
    if not build:
        return f"ok  {path}  ({spec.name})"
    from ..policy import SoundActPolicy

    try:
        n = sum(p.numel() for p in SoundActPolicy(spec).parameters())
    except SoundactError as exc:
        raise SoundactError(f"{path}: builds badly:\n{exc}") from None
    return f"ok  {path}  ({spec.name}, {n / 1e6:.1f} M parameters)"


def validate(args) -> int:
    """Every file is checked and reported, whatever an earlier one did: a broken file or plugin breaks only
    its own line. Validation never writes anything."""
    failures = 0
    overlays = overlays_from_args(args)
    for path in args.files:
        try:
            print(_check_one(path, overlays, args.build))
        except SoundactError as exc:
            failures += 1
            print(exc, file=sys.stderr)
        except Exception:  # noqa: BLE001 - a bug: its traceback is shown, and the other files are still checked
            failures += 1
            print(f"{path}: unexpected error (a bug in soundact or a plugin; please report it):", file=sys.stderr)
            traceback.print_exc(file=sys.stderr)
    if failures:
        print(f"{failures} of {len(args.files)} spec file(s) invalid", file=sys.stderr)
    return 1 if failures else 0


def show(args) -> int:
    overlays = overlays_from_args(args)
    print(dump_spec(load_spec(args.file, *overlays)), end="")
    # right for the resolved spec, but a mistake in the base file all the same: say so, on stderr (stdout is YAML)
    for path, problem, by in masked_problems(args.file, *overlays):
        print(f"note: {args.file}: {path or '<top level>'}: {problem}; masked by {by}", file=sys.stderr)
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("spec", help="validate or show policy specs")
    s = p.add_subparsers(dest="spec_command", required=True)
    v = s.add_parser("validate", help="check spec files (every component and parameter); exit 1 if any is invalid")
    v.add_argument("files", nargs="+")
    add_overlay_arguments(v)
    v.add_argument("--build", action="store_true",
                   help="also build each model (slower): runs the components' constructor checks too")
    v.set_defaults(func=validate)
    sh = s.add_parser("show", help="print the fully resolved spec, every default filled in (notes on stderr "
                                   "where an overlay masks an invalid field of the base spec)")
    sh.add_argument("file")
    add_overlay_arguments(sh)
    sh.set_defaults(func=show)
