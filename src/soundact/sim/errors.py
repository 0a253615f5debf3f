"""The simulator's error: a setting, scenario, scene size or sound that cannot be simulated as asked.

A :class:`~soundact.errors.SoundactError` (the CLI prints it in one line) and still a ``ValueError`` for code that
caught the simulator's errors by that type before.
"""

from __future__ import annotations

from ..errors import SoundactError


class SimError(SoundactError, ValueError):
    """Options the simulator cannot run with; the message names the option, what it expects and what it got."""
