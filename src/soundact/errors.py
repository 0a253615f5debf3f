"""The root of every error soundact raises on purpose: ``except soundact.SoundactError`` catches them all.

Each kind also keeps the builtin base it had before (``SpecError`` is still a ``ValueError``, ``RegistryError``
a ``LookupError``), so code written against those keeps working. The ``soundact`` command prints a
``SoundactError``'s message without a traceback; any other exception is a bug and keeps its traceback.
This module imports nothing, so every other module can import it.
"""

from __future__ import annotations

__all__ = ["DatasetError", "PolicyConfigError", "SoundactError", "TrainingError"]


class SoundactError(Exception):
    """Bad input or state the user can fix; the message says what was wrong and where (file, field, value)."""


class TrainingError(SoundactError, ValueError):
    """A training run that cannot start as asked: its run folder holds something else, or its arguments are invalid."""


class DatasetError(SoundactError, ValueError):
    """A dataset that cannot be read or an episode that cannot be written; the message says where and why."""


class PolicyConfigError(SoundactError, ValueError):
    """A run-time setting of a built policy that does not exist (head weights, ...). Here rather than in
    ``policy`` so that the layers below the policy (``accel``) can raise it without importing the policy."""
