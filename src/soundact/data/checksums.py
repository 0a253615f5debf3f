"""Per-episode checksums: what lets ``verify()`` tell that stored bytes changed after they were appended.

The format's rules catch damage that breaks a rule (a NaN, an index outside its episode, a rate that makes steps
the wrong length), but not damage that keeps every value plausible: two swapped chunks of the state array, a
repainted image patch, a click written into the audio, a lost chunk read back as zeros. So each episode records,
when it is appended, a BLAKE2b digest (16 bytes) of each array's slice as stored: its dtype, its shape and its
little-endian bytes. ``verify()`` recomputes them. The digests are a check against accident, not a signature:
whoever can write the store can write new ones.

Stores written before the digests existed have none; they are still read, and ``verify()`` says it could not
compare (``soundact data verify`` prints it).
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from ..errors import DatasetError

ATTRIBUTE = "episode_checksums"  # meta group attribute: one {array: hex digest} per committed episode
ALGORITHM = "blake2b-128"


def digest(values: np.ndarray) -> str:
    """The digest of one array slice as stored: dtype, shape and little-endian bytes."""
    a = np.ascontiguousarray(values)
    a = a.astype(a.dtype.newbyteorder("<"), copy=False)
    h = hashlib.blake2b(digest_size=16)
    h.update(f"{a.dtype.str}{list(a.shape)}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def episode_digests(arrays: dict[str, np.ndarray]) -> dict[str, str]:
    """One digest per array of an episode, keyed by the array's name (``image``, ..., ``audio``)."""
    return {name: digest(values) for name, values in sorted(arrays.items())}


def read(value: Any, n_episodes: int, where: object) -> list[dict | None] | None:
    """The attribute as read from a store: None where it has none (a store from before the checksums); else one
    entry per committed episode, None for an episode appended before (to such a store)."""
    if value is None:
        return None
    if not isinstance(value, list) or len(value) < n_episodes \
            or not all(x is None or isinstance(x, dict) for x in value[:n_episodes]):
        raise DatasetError(
            f"{where}: meta attribute {ATTRIBUTE} has {len(value) if isinstance(value, list) else 'no'} entries for "
            f"{n_episodes} episodes (one mapping, or null, per episode), got {value!r:.80}"
        )
    return [None if x is None else dict(x) for x in value[:n_episodes]]
