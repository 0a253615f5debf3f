"""One episode: :class:`Episode`, what a store reads back, and what
:meth:`EpisodeStore.append_episode <soundact.data.store.EpisodeStore.append_episode>` accepts: one episode's arrays
checked against the format (``docs/dataset-format.md``) and the store's shapes, before anything
is written, so a refused episode leaves the store as it was. Every refusal names the episode and the array.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import DatasetError
from .layout import Shapes


@dataclass
class Episode:
    """One episode's arrays. ``audio_index`` is local: it indexes this episode's ``audio``."""

    image: np.ndarray  # uint8 [T, H, W, 3]
    state: np.ndarray  # float32 [T, D]
    action: np.ndarray  # float32 [T, A]
    timestamp: np.ndarray  # float64 [T]
    audio: np.ndarray  # float32 [C, n]
    audio_index: np.ndarray  # int64 [T], local
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.state.shape[0])

    def arrays(self) -> dict[str, Any]:
        """Keyword arguments for :meth:`EpisodeStore.append_episode` (copying an episode between stores)."""
        return dict(
            image=self.image,
            state=self.state,
            action=self.action,
            timestamp=self.timestamp,
            audio=self.audio,
            audio_index=self.audio_index,
            info=dict(self.info),
        )


def jsonable(value: Any, where: str) -> Any:
    """Round-trip through JSON so that what is stored is exactly what a reader gets back."""
    try:
        return json.loads(json.dumps(value, default=_np_default, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"{where} must be JSON-serialisable (plain numbers, strings, lists, dicts): {exc}") from None


def _np_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def validate_episode(*, image: Any, state: Any, action: Any, timestamp: Any, audio: Any, audio_index: Any,
                     info: Any, shapes: Shapes, where: str) -> dict[str, Any]:
    """The episode as the store writes it (uint8 images, float32 arrays, float64 timestamps, int64 audio
    indices, JSON info), or a :class:`DatasetError` saying what is wrong, ``where`` first."""
    ep = {
        "image": _image(image, where),
        "state": _float_array(state, "state", where, 2, np.float32),
        "action": _float_array(action, "action", where, 2, np.float32),
        "timestamp": _float_array(timestamp, "timestamp", where, 1, np.float64),
        "audio": _float_array(audio, "audio", where, 2, np.float32),
        "audio_index": _audio_index(audio_index, where),
    }
    _check_lengths(ep, where)
    _check_shapes(ep, shapes, where)
    _check_order(ep, where)
    if info is None:
        info = {}
    if not isinstance(info, dict):
        raise DatasetError(f"{where}: info must be a dict or None, got {type(info).__name__}")
    ep["info"] = jsonable(info, f"{where}: info")
    return ep


def _image(image: Any, where: str) -> np.ndarray:
    image = _as_array(image, "image", where)
    if image.dtype != np.uint8:
        raise DatasetError(
            f"{where}: image must be uint8 RGB in 0..255, got dtype {image.dtype} "
            "(convert floats in [0, 1] with (x * 255).round().astype(np.uint8))"
        )
    if image.ndim != 4 or image.shape[3] != 3:
        raise DatasetError(f"{where}: image must be [T, H, W, 3], got shape {list(image.shape)}")
    if image.shape[0] < 1:
        raise DatasetError(f"{where}: an episode needs at least one step, got T=0")
    return image


def _audio_index(audio_index: Any, where: str) -> np.ndarray:
    audio_index = _as_array(audio_index, "audio_index", where)
    if not np.issubdtype(audio_index.dtype, np.integer):
        raise DatasetError(f"{where}: audio_index must be integers (sample indices), got dtype {audio_index.dtype}")
    if audio_index.ndim != 1:
        raise DatasetError(f"{where}: audio_index must be [T], got shape {list(audio_index.shape)}")
    return audio_index.astype(np.int64)


def _check_lengths(ep: dict[str, np.ndarray], where: str) -> None:
    t = ep["image"].shape[0]
    for name in ("state", "action", "timestamp", "audio_index"):
        if ep[name].shape[0] != t:
            raise DatasetError(f"{where}: {name} has {ep[name].shape[0]} steps but image has {t}")


def _check_shapes(ep: dict[str, np.ndarray], sh: Shapes, where: str) -> None:
    """Against the shapes the store has fixed (those still None are fixed by this episode)."""
    image, audio = ep["image"], ep["audio"]
    if sh.image_shape is not None and tuple(image.shape[1:3]) != sh.image_shape:
        raise DatasetError(
            f"{where}: image is {image.shape[1]}x{image.shape[2]} (HxW) but the dataset's images are "
            f"{sh.image_shape[0]}x{sh.image_shape[1]}"
        )
    for name, want in (("state", sh.state_dim), ("action", sh.action_dim)):
        if want is not None and ep[name].shape[1] != want:
            raise DatasetError(f"{where}: {name} has {ep[name].shape[1]} dims per step, the dataset has {want}")
    if sh.audio_channels is not None and audio.shape[0] != sh.audio_channels:
        raise DatasetError(
            f"{where}: audio has {audio.shape[0]} channels, the dataset has {sh.audio_channels} "
            "(audio is channel-first: [C, n])"
        )


def _check_order(ep: dict[str, np.ndarray], where: str) -> None:
    """Timestamps strictly increase; audio indices stay within the episode's audio and never decrease."""
    timestamp, audio_index = ep["timestamp"], ep["audio_index"]
    t, n_a = len(timestamp), ep["audio"].shape[1]
    if t > 1 and not np.all(np.diff(timestamp) > 0):
        k = int(np.argmax(np.diff(timestamp) <= 0))
        raise DatasetError(
            f"{where}: timestamp must be strictly increasing; step {k + 1} ({timestamp[k + 1]!r}) "
            f"follows {timestamp[k]!r}"
        )
    if t and (audio_index.min() < 0 or audio_index.max() > n_a):
        bad = int(np.argmax((audio_index < 0) | (audio_index > n_a)))
        raise DatasetError(
            f"{where}: audio_index[{bad}] = {audio_index[bad]} is outside [0, {n_a}] (the episode's audio has {n_a} samples)"
        )
    if t > 1 and np.any(np.diff(audio_index) < 0):
        k = int(np.argmax(np.diff(audio_index) < 0))
        raise DatasetError(
            f"{where}: audio_index must be non-decreasing; step {k + 1} ({audio_index[k + 1]}) follows {audio_index[k]}"
        )


def _as_array(x: Any, name: str, where: str) -> np.ndarray:
    if hasattr(x, "detach"):  # a torch tensor
        x = x.detach().cpu().numpy()
    try:
        return np.asarray(x)
    except Exception as exc:  # noqa: BLE001
        raise DatasetError(f"{where}: {name} is not array-like: {exc}") from None


def _float_array(x: Any, name: str, where: str, ndim: int, dtype: type) -> np.ndarray:
    arr = _as_array(x, name, where)
    if not np.issubdtype(arr.dtype, np.floating):
        raise DatasetError(f"{where}: {name} must be floating point, got dtype {arr.dtype}")
    if arr.ndim != ndim:
        dims = {1: "[T]", 2: "[T, D]" if name != "audio" else "[C, n]"}[ndim]
        raise DatasetError(f"{where}: {name} must be {dims}, got shape {list(arr.shape)}")
    if arr.size and not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0].tolist()
        raise DatasetError(f"{where}: {name} has a non-finite value {arr[tuple(bad)]} at index {bad}")
    out: np.ndarray = arr.astype(dtype, copy=False)
    if dtype == np.float32 and out.size and not np.all(np.isfinite(out)):
        raise DatasetError(f"{where}: {name} overflows float32")
    return out
