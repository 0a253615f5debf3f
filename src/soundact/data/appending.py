"""The two writes of an append that touch many arrays: the episode's data after the committed prefix, and the
truncation of what an interrupted append left beyond it (:meth:`EpisodeStore.append_episode` orders them with
the boundaries and the commit; docs/dataset-format.md, "Commit point")."""

from __future__ import annotations

from typing import Any

import numpy as np

from . import checksums
from .layout import AUDIO_ARRAY, STEP_ARRAYS


def write_episode_data(arrays: dict[str, Any], ep: dict[str, np.ndarray], n0: int, m0: int) -> dict[str, np.ndarray]:
    """Write an episode's arrays after ``n0`` steps and ``m0`` audio samples; returns them as stored (what the
    checksums are taken of)."""
    t, n_a = ep["state"].shape[0], ep["audio"].shape[1]
    stored: dict[str, np.ndarray] = {}
    for name in STEP_ARRAYS:
        arr = arrays[name]
        arr.resize((n0 + t,) + tuple(arr.shape[1:]))
        values = ep[name] + m0 if name == "audio_index" else ep[name]
        stored[name] = np.asarray(values, dtype=STEP_ARRAYS[name])
        arr[n0 : n0 + t] = stored[name]
    au = arrays[AUDIO_ARRAY]
    au.resize((au.shape[0], m0 + n_a))
    stored[AUDIO_ARRAY] = np.asarray(ep["audio"], dtype=np.float32)
    if n_a:
        au[:, m0 : m0 + n_a] = stored[AUDIO_ARRAY]
    return stored


def truncate_tail(group: Any, arrays: dict[str, Any], n0: int, m0: int, info: list[dict],
                  sums: list[dict | None] | None) -> None:
    """Cut every array back to the ``n0`` committed steps and ``m0`` samples, and the per-episode lists to the
    ``len(info)`` committed episodes."""
    n_ep = len(info)
    for name in STEP_ARRAYS:
        arr = arrays[name]
        if arr.shape[0] != n0:
            arr.resize((n0,) + tuple(arr.shape[1:]))
    au = arrays[AUDIO_ARRAY]
    if au.shape[1] != m0:
        au.resize((au.shape[0], m0))
    meta = group["meta"]
    for name in ("episode_ends", "audio_episode_ends"):
        if meta[name].shape[0] != n_ep:
            meta[name].resize((n_ep,))
    if len(meta.attrs.get("episode_info", [])) != n_ep:
        meta.attrs["episode_info"] = list(info)
    on_disk = meta.attrs.get(checksums.ATTRIBUTE)
    if isinstance(on_disk, list) and len(on_disk) != n_ep:
        meta.attrs[checksums.ATTRIBUTE] = list(sums or [])
