"""The ``soundact`` command. Each sub-command lives in its own module with ``add_parser(subparsers)``."""

from __future__ import annotations

import argparse
import importlib
import sys

from ..errors import SoundactError

# modules under soundact.cli, each contributing sub-commands
COMMAND_MODULES = [
    "components",
    "spec",
    "train",
    "eval",
    "ablate",
    "demo",
    "sim",
]


class CliError(SoundactError):
    """An error the user can fix; printed without a traceback."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="soundact", description="soundact: robot manipulation policies that hear in stereo and see through a wrist camera"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(f"{__name__}.{name}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    # every deliberate error is a SoundactError (a missing input file too); anything else is a bug: traceback
    except (SoundactError, FileNotFoundError) as exc:
        print(f"soundact {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
