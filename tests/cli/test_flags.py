"""Numeric CLI flags: each has a range (soundact.cli.flags)."""

from __future__ import annotations


def test_no_numeric_flag_is_left_unbounded():
    """Every int or float flag of every command goes through flags.int_in / float_in (a range, one-line errors
    naming the flag), or is a spec overlay the spec's bounds check; a bare int or float type would let -1, 0 or
    1e300 through to the command."""
    import argparse

    from soundact.cli import build_parser

    def walk(parser, prefix):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    yield from walk(sub, [*prefix, name])
            elif action.type in (int, float):
                yield f"soundact {' '.join(prefix)} {'/'.join(action.option_strings) or action.dest}"

    # these two are spec overlays (--set training.epochs=N): the spec's own bounds check them, naming the field
    overlays = {"soundact train --epochs", "soundact train --batch-size"}
    assert set(walk(build_parser(), [])) == overlays
