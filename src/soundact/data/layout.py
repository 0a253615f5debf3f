"""The episode store's fixed layout: array names and dtypes, chunk sizes, attributes (``docs/dataset-format.md``).

Kept apart from :mod:`.store` (reading and writing) and :mod:`.checks` (its rules) so that both share one
definition of the format.
"""

from __future__ import annotations

from typing import Any

from ..errors import DatasetError

FORMAT = "soundact-episodes"
VERSION = 1

# Per-step arrays, in the order they are written, with their on-disk dtype.
STEP_ARRAYS: dict[str, str] = {
    "image": "uint8",
    "state": "float32",
    "action": "float32",
    "timestamp": "float64",
    "audio_index": "int64",
}
AUDIO_ARRAY = "audio"
# Fill value of the episode-end arrays: an entry that reads -1 was allocated by a resize but its chunk was
# never written (an append interrupted at the commit point), so it is not committed.
UNWRITTEN = -1
# Target uncompressed chunk size for images: small enough that a 2-step window reads little beyond itself.
IMAGE_CHUNK_BYTES = 1 << 18
LOWDIM_CHUNK = 1024
AUDIO_CHUNK = 1 << 16
REQUIRED_META = ("control_rate", "audio_rate")
# Group attribute of stores whose writer wrote every chunk, all-fill-value ones included (zarr skips those by
# default, and reads a missing chunk as fill values): in such a store a missing chunk file is always damage.
ALL_CHUNKS = "every_chunk_written"
WRITE_ALL = {"write_empty_chunks": True}


def chunks_over(arr: Any, extent: int, axis: str):
    """(index, chunk coords, (lo, hi)) of each chunk of ``arr`` that holds part of the first ``extent`` entries
    along its step axis (axis 0; axis 1 for the channel-first audio). The other axes are whole."""
    ax = 1 if axis == "audio" else 0
    for other in range(arr.ndim):
        if other != ax and arr.shape[other] > arr.chunks[other]:
            raise DatasetError(f"{arr.path}: chunked along axis {other}, which this format never writes")
    size = arr.chunks[ax]
    if any(int(c) < 1 for c in arr.chunks):
        raise DatasetError(f"{arr.path}: chunk shape {list(arr.chunks)} has an empty axis (zarr.json is damaged)")
    for k in range(-(-extent // size)):
        lo, hi = k * size, min((k + 1) * size, extent)
        coords = [0] * arr.ndim
        coords[ax] = k
        index = [slice(None)] * arr.ndim
        index[ax] = slice(lo, hi)
        yield tuple(index), tuple(coords), (lo, hi)
