"""Argument types for numeric flags: every count, size and seed has a range that makes sense, checked by argparse
so a bad value is one line naming the flag (``argument --episodes: expected an integer >= 1, got '-1'``) before
anything runs. A flag left out keeps its ``None`` default: the command's own default applies."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def int_in(lo: int, hi: int | None = None) -> Callable[[str], int]:
    want = f"an integer >= {lo}" if hi is None else f"an integer in [{lo}, {hi}]"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        if value < lo or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
        return value

    parse.__name__ = "int"  # argparse names the type in its own messages
    return parse


def float_in(lo: float, hi: float) -> Callable[[str], float]:
    want = f"a finite number in [{lo:g}, {hi:g}]"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        if not math.isfinite(value) or not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
        return value

    parse.__name__ = "float"
    return parse


COUNT = int_in(1)  # episodes, steps, repeats, seeds: at least one
SEED = int_in(0)
IMAGE_SIZE = int_in(16, 640)  # the simulator's render sizes (square, pixels)
WORKERS = int_in(0, 256)
