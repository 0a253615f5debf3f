"""The runtime's errors: what a robot loop catches to stop the arm safely.

Bad input is an :class:`ObservationError` (the policy's own error for observations that do not fit its spec);
a predicted chunk that must not reach the arm (NaN/Inf, out of range, wrong shape) is an :class:`UnsafeActionError`.
Both are :class:`soundact.SoundactError` and ``ValueError``.
"""

from __future__ import annotations

from ..errors import SoundactError
from ..policy import ObservationError


class AudioInputError(ObservationError):
    """An audio block (or a buffer's setup) that cannot be taken as normalised stereo audio."""


class UnsafeActionError(SoundactError, ValueError):
    """A predicted chunk that must not be executed (NaN/Inf values, out of the trained range, or a wrong shape)."""


class RunnerClosedError(SoundactError, RuntimeError):
    """A runner used after :meth:`close`: its background worker is gone."""


__all__ = ["AudioInputError", "ObservationError", "RunnerClosedError", "UnsafeActionError"]


class RunnerConfigError(SoundactError, ValueError):
    """A runner set up with impossible settings (steps per chunk, control rate, threshold)."""
