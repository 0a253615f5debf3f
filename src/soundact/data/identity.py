"""A dataset's identity: what a resumed run checks it is still training on.

The digest covers the episode boundaries (steps and audio samples), the metadata (rates, names, microphone
layout), the shapes, and every state, action and audio-index value: what the normaliser is fitted on and what
the windows are cut by. Images and audio samples are left out (hashing gigabytes at every start would cost more
than the check is worth); a dataset edited only there keeps its digest. Stored bytes are hashed, never computed
floats, so a dataset has the same digest on every machine.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

import numpy as np

from .store import EpisodeStore


def dataset_identity(store: EpisodeStore) -> dict[str, Any]:
    h = hashlib.sha256()
    # provenance (where an import came from) is not content: the same data imported from another folder is the same
    meta = {k: v for k, v in store.meta.items() if k != "imported_from"}
    h.update(json.dumps(meta, sort_keys=True).encode())
    h.update(repr((store.image_shape, store.state_dim, store.action_dim, store.audio_channels)).encode())
    for ends in (store.episode_ends, store.audio_episode_ends):
        h.update(np.ascontiguousarray(ends, dtype="<i8").tobytes())
    n = store.num_steps
    for name in ("state", "action", "audio_index"):
        if n:
            values = store.read_steps(name, 0, n)
            h.update(np.ascontiguousarray(values, dtype=values.dtype.newbyteorder("<")).tobytes())
    return {"path": str(store.path), "episodes": store.num_episodes, "steps": n, "digest": h.hexdigest()}
