"""The episode store's fixed layout: array names and dtypes, chunk sizes, attributes (``docs/dataset-format.md``).

Kept apart from :mod:`.store` (reading and writing) and :mod:`.checks` (its rules) so that both share one
definition of the format.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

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


@dataclass
class Shapes:
    """The array shapes a store fixes: given to ``create()``, or taken from its first episode."""

    image_shape: tuple[int, int] | None
    state_dim: int | None
    action_dim: int | None
    audio_channels: int | None

    @property
    def complete(self) -> bool:
        return None not in (self.image_shape, self.state_dim, self.action_dim, self.audio_channels)

    @classmethod
    def from_args(cls, p: Path, meta: dict, image_shape, state_dim, action_dim, audio_channels) -> Shapes:
        def pos_int(v: Any, what: str) -> int:
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise DatasetError(f"{p}: {what} must be a positive int, got {v!r}")
            return int(v)

        def pick(given, meta_value, what):
            if given is not None and meta_value is not None and given != meta_value:
                raise DatasetError(f"{p}: {what} is {given!r} but meta says {meta_value!r}")
            return given if given is not None else meta_value

        m_img = tuple(meta["image_size"]) if isinstance(meta.get("image_size"), (list, tuple)) else None
        img = pick(tuple(image_shape) if image_shape is not None else None, m_img, "image_shape")
        if img is not None:
            if len(img) != 2:
                raise DatasetError(f"{p}: image_shape must be (H, W), got {img!r}")
            img = (pos_int(img[0], "image height"), pos_int(img[1], "image width"))
        names = lambda k: len(meta[k]) if isinstance(meta.get(k), list) else None  # noqa: E731
        sd = pick(state_dim, names("state_names"), "state_dim (vs len(state_names))")
        ad = pick(action_dim, names("action_names"), "action_dim (vs len(action_names))")
        ac = pick(audio_channels, meta.get("audio_channels"), "audio_channels")
        return cls(
            image_shape=img,
            state_dim=None if sd is None else pos_int(sd, "state_dim"),
            action_dim=None if ad is None else pos_int(ad, "action_dim"),
            audio_channels=None if ac is None else pos_int(ac, "audio_channels"),
        )

    def fill_from(self, ep: dict) -> None:
        self.image_shape = self.image_shape or (int(ep["image"].shape[1]), int(ep["image"].shape[2]))
        self.state_dim = self.state_dim or int(ep["state"].shape[1])
        self.action_dim = self.action_dim or int(ep["action"].shape[1])
        self.audio_channels = self.audio_channels or int(ep["audio"].shape[0])

    def update_meta(self, meta: dict) -> None:
        if self.image_shape is not None:
            meta["image_size"] = list(self.image_shape)
        if self.audio_channels is not None:
            meta["audio_channels"] = self.audio_channels


def create_data_arrays(group: Any, sh: Shapes) -> dict[str, Any]:
    """The empty data arrays of a store whose shapes are known, chunked as the format says."""
    assert sh.image_shape is not None  # the caller checked sh.complete
    h, w = sh.image_shape
    frames = max(1, IMAGE_CHUNK_BYTES // (h * w * 3))
    specs = {
        "image": ((0, h, w, 3), (frames, h, w, 3)),
        "state": ((0, sh.state_dim), (LOWDIM_CHUNK, sh.state_dim)),
        "action": ((0, sh.action_dim), (LOWDIM_CHUNK, sh.action_dim)),
        "timestamp": ((0,), (LOWDIM_CHUNK,)),
        "audio_index": ((0,), (LOWDIM_CHUNK,)),
    }
    data = group["data"]
    out = {}
    for name, (shape, chunks) in specs.items():
        out[name] = data.create_array(
            name, shape=shape, dtype=STEP_ARRAYS[name], chunks=chunks, fill_value=0, config=WRITE_ALL
        )
    out[AUDIO_ARRAY] = data.create_array(
        AUDIO_ARRAY, shape=(sh.audio_channels, 0), dtype="float32", chunks=(sh.audio_channels, AUDIO_CHUNK),
        fill_value=0, config=WRITE_ALL,
    )
    return out


def create_layout(group: Any, meta: dict, shapes: Shapes) -> None:
    """An empty store's groups, boundary arrays and attributes in a new zarr group (the data arrays too when
    ``shapes`` is complete; else the first episode creates them)."""
    group.create_group("data")
    mg = group.create_group("meta")
    for name in ("episode_ends", "audio_episode_ends"):
        mg.create_array(name, shape=(0,), dtype="int64", chunks=(LOWDIM_CHUNK,), fill_value=UNWRITTEN,
                        config=WRITE_ALL)
    mg.attrs.update({"episode_info": [], "episode_checksums": []})  # see data/checksums.py
    shapes.update_meta(meta)
    group.attrs.update({"format": FORMAT, "version": VERSION, "meta": meta, ALL_CHUNKS: True})
    if shapes.complete:
        create_data_arrays(group, shapes)
