"""The episode store: one zarr (v3) group per dataset, for simulated and real recordings alike.

The layout is fixed by ``docs/dataset-format.md``. In short: per-step arrays at the control rate under
``data/`` (concatenated over episodes), the audio as one continuous channel-first stream ``data/audio``
at its own rate, and the episode boundaries under ``meta/``.

Appending is crash-safe. An episode's data arrays, its audio, ``meta/audio_episode_ends`` and its info
are written first; ``meta/episode_ends`` is written last and is the commit point. A reader only sees
the episodes ``meta/episode_ends`` lists; anything after them (an *orphan tail* left by an interrupted
append) is ignored, and the next append truncates it before writing. zarr's local store writes every
file through a temporary file and a rename, so a single chunk or metadata write is atomic.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DatasetError
from .checks import check_rates
from .layout import (
    ALL_CHUNKS,
    AUDIO_ARRAY,
    AUDIO_CHUNK,
    FORMAT,
    IMAGE_CHUNK_BYTES,
    LOWDIM_CHUNK,
    REQUIRED_META,
    STEP_ARRAYS,
    UNWRITTEN,
    VERSION,
    WRITE_ALL,
)

__all__ = ["AUDIO_ARRAY", "FORMAT", "STEP_ARRAYS", "VERSION", "DatasetError", "Episode", "EpisodeStore"]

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


def _zarr():
    import zarr  # deferred: importing soundact must stay cheap

    return zarr


def _jsonable(value: Any, where: str) -> Any:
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


class EpisodeStore:
    """Read and append episodes of a soundact dataset (a zarr v3 group on disk).

    ``EpisodeStore.create(path, meta, ...)`` makes a new store; ``EpisodeStore.open(path)`` opens one to read
    (``mode="a"`` to append). Array shapes (image size, state and action dims, audio channels) are given to
    :meth:`create` or taken from the first appended episode; every later episode must match them.
    """

    def __init__(self, path: str | Path, group: Any, mode: str):
        # use create() / open()
        self.path = Path(path)
        self._group = group
        self._mode = mode
        self._load()

    # -- construction -------------------------------------------------------------------------------
    @classmethod
    def create(
        cls,
        path: str | Path,
        meta: dict,
        *,
        image_shape: tuple[int, int] | None = None,
        state_dim: int | None = None,
        action_dim: int | None = None,
        audio_channels: int | None = None,
    ) -> EpisodeStore:
        """Create an empty store at ``path``, which must not exist yet.

        There is no ``overwrite``: deleting a store before its replacement is whole would lose it if the new one
        then fails. To replace a store, create the new one in :func:`soundact.staging.staged_folder` and let it
        swap the new store in when complete (as ``import_lerobot`` does).

        ``meta`` must give ``control_rate`` (Hz) and ``audio_rate`` (Hz); see the format doc for the rest.
        ``image_shape`` (H, W), ``state_dim``, ``action_dim`` and ``audio_channels`` fix the array shapes now;
        any left out is taken from ``meta`` (``image_size``, ``state_names``, ``action_names``,
        ``audio_channels``) or else from the first appended episode.
        """
        p = Path(path)
        if p.exists():
            raise DatasetError(f"{p}: already exists (open it to append, or write the new store elsewhere)")
        if not isinstance(meta, dict):
            raise DatasetError(f"{p}: meta must be a dict, got {type(meta).__name__}")
        meta = _jsonable(meta, f"{p}: meta")
        for key in REQUIRED_META:
            if key not in meta:
                raise DatasetError(f"{p}: meta needs {key!r} (required: {', '.join(REQUIRED_META)})")
            v = meta[key]
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
                raise DatasetError(f"{p}: meta[{key!r}] must be a positive number, got {v!r}")
        if float(meta["audio_rate"]) != int(meta["audio_rate"]):
            raise DatasetError(f"{p}: meta['audio_rate'] must be a whole number of Hz, got {meta['audio_rate']!r}")
        meta["audio_rate"] = int(meta["audio_rate"])
        check_rates(p, meta["control_rate"], meta["audio_rate"], DatasetError)

        shapes = _Shapes.from_args(p, meta, image_shape, state_dim, action_dim, audio_channels)
        zarr = _zarr()
        try:
            group = zarr.open_group(str(p), mode="w-")
        except Exception as exc:  # noqa: BLE001 - re-raised with context
            raise DatasetError(f"{p}: cannot create the store: {exc}") from None
        group.create_group("data")
        mg = group.create_group("meta")
        for name in ("episode_ends", "audio_episode_ends"):
            mg.create_array(name, shape=(0,), dtype="int64", chunks=(LOWDIM_CHUNK,), fill_value=UNWRITTEN,
                            config=WRITE_ALL)
        mg.attrs["episode_info"] = []
        shapes.update_meta(meta)
        group.attrs.update({"format": FORMAT, "version": VERSION, "meta": meta, ALL_CHUNKS: True})
        if shapes.complete:
            _create_data_arrays(group, shapes)
        return cls(p, group, "a")

    @classmethod
    def open(cls, path: str | Path, mode: str = "r") -> EpisodeStore:
        """Open an existing store; ``mode="r"`` to read, ``"a"`` to append as well."""
        p = Path(path)
        if mode not in ("r", "a"):
            raise DatasetError(f"{p}: mode must be 'r' or 'a', got {mode!r}")
        if not p.exists():
            raise DatasetError(f"{p}: no such dataset (the path does not exist)")
        if not (p / "zarr.json").is_file():
            raise DatasetError(f"{p}: not a soundact dataset (no zarr.json: not a zarr v3 group)")
        zarr = _zarr()
        try:
            group = zarr.open_group(str(p), mode="r" if mode == "r" else "r+")
        except Exception as exc:  # noqa: BLE001
            raise DatasetError(f"{p}: cannot open as a zarr group: {exc}") from None
        attrs = dict(group.attrs)
        if attrs.get("format") != FORMAT:
            raise DatasetError(
                f"{p}: not a soundact dataset (zarr.json attribute format is {attrs.get('format')!r}, expected {FORMAT!r})"
            )
        if attrs.get("version") != VERSION:
            raise DatasetError(
                f"{p}: dataset format version {attrs.get('version')!r} is not supported (this soundact reads version {VERSION})"
            )
        try:
            return cls(p, group, mode)
        except DatasetError:
            raise
        except Exception as exc:  # noqa: BLE001 - zarr raises many kinds for a damaged array's metadata
            raise DatasetError(
                f"{p}: cannot be read as a soundact dataset: an array's or group's metadata (zarr.json) is damaged "
                f"({type(exc).__name__}: {exc})"
            ) from None

    # -- reading ------------------------------------------------------------------------------------
    def _load(self) -> None:
        """Read the boundaries and check that every array covers what they promise."""
        p, g = self.path, self._group
        attrs = dict(g.attrs)
        meta = attrs.get("meta")
        if not isinstance(meta, dict):
            raise DatasetError(f"{p}: zarr.json has no 'meta' attribute dict")
        for key in REQUIRED_META:
            if key not in meta:
                raise DatasetError(f"{p}: meta lacks {key!r}")
            v = meta[key]  # checked as create() checks them: the rates are read as numbers everywhere
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise DatasetError(f"{p}: meta[{key!r}] must be a positive number, got {v!r}")
        if meta["audio_rate"] != int(meta["audio_rate"]):
            raise DatasetError(f"{p}: meta['audio_rate'] must be a whole number of Hz, got {meta['audio_rate']!r}")
        self._meta = meta
        check_rates(p, meta["control_rate"], meta["audio_rate"], DatasetError)  # else every window is nonsense
        ends = self._read_ends("episode_ends")
        audio_ends = self._read_ends("audio_episode_ends")
        n_ep = len(ends)
        if len(audio_ends) < n_ep:
            raise DatasetError(
                f"{p}: meta/episode_ends lists {n_ep} episodes but meta/audio_episode_ends only {len(audio_ends)}"
            )
        audio_ends = audio_ends[:n_ep]
        if n_ep and not (ends[0] > 0 and np.all(np.diff(ends) > 0)):
            raise DatasetError(f"{p}: meta/episode_ends is not strictly increasing from a positive value: {ends.tolist()}")
        if n_ep and not (audio_ends[0] >= 0 and np.all(np.diff(audio_ends) >= 0)):
            raise DatasetError(f"{p}: meta/audio_episode_ends is not non-decreasing: {audio_ends.tolist()}")
        info = g["meta"].attrs.get("episode_info", [])
        if not isinstance(info, list) or len(info) < n_ep or not all(isinstance(x, dict) for x in info[:n_ep]):
            raise DatasetError(
                f"{p}: meta attribute episode_info has {len(info) if isinstance(info, list) else 'no'} entries "
                f"for {n_ep} episodes (one mapping per episode), got {info!r:.80}"
            )
        self._ends = ends
        self._audio_ends = audio_ends
        self._info = [dict(x) for x in info[:n_ep]]

        data = g.get("data")
        names = list(STEP_ARRAYS) + [AUDIO_ARRAY]
        present = [n for n in names if data is not None and n in data]
        self._arrays: dict[str, Any] = {}
        if not present:
            if n_ep:
                raise DatasetError(f"{p}: meta/episode_ends lists {n_ep} episodes but there are no data arrays")
            self._shapes = _Shapes.from_args(p, meta, None, None, None, None)
            return
        missing = [n for n in names if n not in present]
        if missing:
            raise DatasetError(f"{p}: missing array(s) {', '.join('data/' + m for m in missing)}")
        for n in names:
            self._arrays[n] = data[n].with_config(WRITE_ALL)
        n_steps = int(ends[-1]) if n_ep else 0
        n_audio = int(audio_ends[-1]) if n_ep else 0
        for n in STEP_ARRAYS:
            a = self._arrays[n]
            if str(a.dtype) != STEP_ARRAYS[n]:
                raise DatasetError(f"{p}: data/{n} has dtype {a.dtype}, expected {STEP_ARRAYS[n]}")
            if a.shape[0] < n_steps:
                raise DatasetError(f"{p}: meta/episode_ends says {n_steps} steps but data/{n} has {a.shape[0]}")
        a = self._arrays[AUDIO_ARRAY]
        if str(a.dtype) != "float32" or a.ndim != 2:
            raise DatasetError(f"{p}: data/audio must be float32 [C, M], got {a.dtype} {list(a.shape)}")
        if a.shape[1] < n_audio:
            raise DatasetError(
                f"{p}: meta/audio_episode_ends says {n_audio} audio samples but data/audio has {a.shape[1]}"
            )
        img = self._arrays["image"]
        if img.ndim != 4 or img.shape[3] != 3:
            raise DatasetError(f"{p}: data/image must be [N, H, W, 3], got {list(img.shape)}")
        self._shapes = _Shapes(
            image_shape=(int(img.shape[1]), int(img.shape[2])),
            state_dim=int(self._arrays["state"].shape[1]),
            action_dim=int(self._arrays["action"].shape[1]),
            audio_channels=int(a.shape[0]),
        )

    def _read_ends(self, name: str) -> np.ndarray:
        g = self._group
        if "meta" not in g or name not in g["meta"]:
            raise DatasetError(f"{self.path}: missing array meta/{name}")
        arr = g["meta"][name]
        vals = np.asarray(self._read(f"meta/{name}", arr, slice(None)), dtype=np.int64)
        # Trailing unwritten entries are an interrupted commit: not part of the dataset.
        k = len(vals)
        while k and vals[k - 1] == UNWRITTEN:
            k -= 1
        vals = vals[:k]
        if np.any(vals == UNWRITTEN):
            raise DatasetError(f"{self.path}: meta/{name} has unwritten entries in the middle: {vals.tolist()}")
        return vals

    def __len__(self) -> int:
        return len(self._ends)

    def __repr__(self) -> str:
        return f"EpisodeStore({str(self.path)!r}, episodes={self.num_episodes}, steps={self.num_steps})"

    # Opened zarr handles do not travel between processes (DataLoader workers): reopen by path.
    def __getstate__(self) -> dict:
        return {"path": str(self.path), "mode": "r"}

    def __setstate__(self, state: dict) -> None:
        other = EpisodeStore.open(state["path"], mode=state["mode"])
        self.__dict__.update(other.__dict__)

    @property
    def num_episodes(self) -> int:
        return len(self._ends)

    @property
    def num_steps(self) -> int:
        return int(self._ends[-1]) if len(self._ends) else 0

    @property
    def num_audio_samples(self) -> int:
        return int(self._audio_ends[-1]) if len(self._audio_ends) else 0

    @property
    def episode_ends(self) -> np.ndarray:
        """Cumulative step count at the end of each committed episode (a copy)."""
        return self._ends.copy()

    @property
    def audio_episode_ends(self) -> np.ndarray:
        return self._audio_ends.copy()

    @property
    def meta(self) -> dict:
        """The dataset's metadata (a copy; rates, microphone layout, names, units, ...)."""
        return json.loads(json.dumps(self._meta))

    @property
    def control_rate(self) -> float:
        return float(self._meta["control_rate"])

    @property
    def audio_rate(self) -> int:
        return int(self._meta["audio_rate"])

    @property
    def image_shape(self) -> tuple[int, int] | None:
        return self._shapes.image_shape

    @property
    def state_dim(self) -> int | None:
        return self._shapes.state_dim

    @property
    def action_dim(self) -> int | None:
        return self._shapes.action_dim

    @property
    def audio_channels(self) -> int | None:
        return self._shapes.audio_channels

    @property
    def every_chunk_written(self) -> bool:
        """Whether the store was written with every chunk (then a missing chunk file is damage)."""
        return bool(self._group.attrs.get(ALL_CHUNKS, False))

    @property
    def group(self) -> Any:
        """The zarr group (for checks and bridges that read it directly)."""
        return self._group

    def array(self, name: str) -> Any:
        """The zarr array ``data/<name>`` (for windowed reads). Only the committed prefix is meaningful."""
        if name not in self._arrays:
            known = ", ".join(self._arrays) or "none yet: the store is empty"
            raise DatasetError(f"{self.path}: no array data/{name} (arrays: {known})")
        return self._arrays[name]

    def _check_index(self, i: int) -> int:
        n = self.num_episodes
        if not isinstance(i, (int, np.integer)) or isinstance(i, bool):
            raise DatasetError(f"{self.path}: episode index must be an int, got {type(i).__name__}")
        j = int(i) + n if i < 0 else int(i)
        if not 0 <= j < n:
            raise DatasetError(f"{self.path}: episode {i} out of range (the dataset has {n} episodes)")
        return j

    def episode_bounds(self, i: int) -> tuple[int, int]:
        """Global step range ``[start, end)`` of episode ``i``."""
        j = self._check_index(i)
        return (int(self._ends[j - 1]) if j else 0), int(self._ends[j])

    def audio_bounds(self, i: int) -> tuple[int, int]:
        """Global audio sample range ``[start, end)`` of episode ``i``."""
        j = self._check_index(i)
        return (int(self._audio_ends[j - 1]) if j else 0), int(self._audio_ends[j])

    def episode_length(self, i: int) -> int:
        a, b = self.episode_bounds(i)
        return b - a

    def episode_info(self, i: int) -> dict:
        return dict(self._info[self._check_index(i)])

    def episode(self, i: int) -> Episode:
        """Episode ``i``'s arrays, with ``audio_index`` local to its audio."""
        j = self._check_index(i)
        s0, s1 = self.episode_bounds(j)
        a0, a1 = self.audio_bounds(j)
        arr = self._arrays
        rd = lambda n, idx: self._read(f"data/{n}", arr[n], idx, f"episode {j}")  # noqa: E731
        return Episode(
            image=rd("image", slice(s0, s1)),
            state=rd("state", slice(s0, s1)),
            action=rd("action", slice(s0, s1)),
            timestamp=rd("timestamp", slice(s0, s1)),
            audio=rd(AUDIO_ARRAY, (slice(None), slice(a0, a1))),
            audio_index=rd("audio_index", slice(s0, s1)) - a0,
            info=dict(self._info[j]),
        )

    def read_steps(self, name: str, start: int, stop: int) -> np.ndarray:
        """Rows ``[start, stop)`` of a per-step array (global indices within the committed steps)."""
        if name not in STEP_ARRAYS:
            raise DatasetError(f"{self.path}: {name!r} is not a per-step array ({', '.join(STEP_ARRAYS)})")
        if not 0 <= start <= stop <= self.num_steps:
            raise DatasetError(f"{self.path}: steps [{start}, {stop}) outside the dataset's {self.num_steps} steps")
        return self._read(f"data/{name}", self.array(name), slice(start, stop), self.episodes_at("steps", start, stop))

    def read_audio(self, start: int, stop: int) -> np.ndarray:
        """Samples ``[start, stop)`` of the audio stream, float32 [C, stop - start]."""
        if not 0 <= start <= stop <= self.num_audio_samples:
            raise DatasetError(
                f"{self.path}: audio samples [{start}, {stop}) outside the dataset's {self.num_audio_samples}"
            )
        return self._read(
            "data/audio", self.array(AUDIO_ARRAY), (slice(None), slice(start, stop)), self.episodes_at("audio", start, stop)
        )

    def _read(self, name: str, arr: Any, index: Any, where: str = "") -> np.ndarray:
        try:
            return np.asarray(arr[index])
        except Exception as exc:  # noqa: BLE001 - zarr and its codecs raise many kinds; re-raised with context
            at = f" ({where})" if where else ""
            raise DatasetError(
                f"{self.path}: {name}{at} cannot be read: a chunk file is truncated or corrupt "
                f"({type(exc).__name__}: {exc}); run EpisodeStore.open(path).verify() to list every bad chunk"
            ) from None

    def episodes_at(self, axis: str, start: int, stop: int) -> str:
        """'episode 3' / 'episodes 3-5': the committed episodes that rows (or samples) [start, stop) belong to."""
        ends = self._ends if axis == "steps" else self._audio_ends
        if stop <= start or not len(ends):
            return ""
        # an episode e covers [ends[e-1], ends[e]); empty episodes (no audio) cover nothing
        first = int(np.searchsorted(ends, start, side="right"))
        last = min(int(np.searchsorted(ends, stop - 1, side="right")), len(ends) - 1)
        return f"episode {first}" if first == last else f"episodes {first}-{last}"

    # -- verification -------------------------------------------------------------------------------
    def verify(self, *, decode: bool = True, silent_audio: bool = False) -> None:
        """Check that the committed data is on disk and says what the format promises, before a long job trusts it.

        Every chunk file the committed episodes need exists and (``decode=True``) decodes; the audio is finite, at
        a float scale and (unless ``silent_audio``) not all zeros in any episode; timestamps, audio indices,
        states and actions keep the format's rules. :mod:`soundact.data.checks` lists the rules.
        Raises :class:`DatasetError` naming the array, the episode and the index (or chunk file).
        Cost: one stat per chunk and one read of the low-dim arrays, plus one read of everything when decoding.
        """
        from .checks import verify_store

        verify_store(self, decode=decode, silent_audio=silent_audio)

    # -- appending ----------------------------------------------------------------------------------
    def append_episode(
        self,
        *,
        image: np.ndarray,
        state: np.ndarray,
        action: np.ndarray,
        timestamp: np.ndarray,
        audio: np.ndarray,
        audio_index: np.ndarray,
        info: dict | None = None,
    ) -> int:
        """Validate and append one episode; returns its index.

        ``image`` uint8 [T, H, W, 3]; ``state`` float [T, D]; ``action`` float [T, A]; ``timestamp`` float [T]
        (seconds since the episode start, strictly increasing); ``audio`` float [C, n] at ``meta.audio_rate``;
        ``audio_index`` int [T], local to ``audio``: the index of the first sample after step t's audio
        (non-decreasing, within [0, n]). Floating arrays are stored as float32 (timestamps float64).
        """
        if self._mode != "a":
            raise DatasetError(f"{self.path}: opened read-only; use EpisodeStore.open(path, mode='a') to append")
        ep = self._validate(image, state, action, timestamp, audio, audio_index, info)
        g = self._group
        if not self._arrays:
            # shapes were not known at create(): the first episode fixes them
            self._shapes.fill_from(ep)
            self._shapes.update_meta(self._meta)
            g.attrs["meta"] = self._meta
            self._arrays = _create_data_arrays(g, self._shapes)

        n_ep = self.num_episodes
        n0, m0 = self.num_steps, self.num_audio_samples
        t, n_a = ep["state"].shape[0], ep["audio"].shape[1]
        self._truncate_tail(n0, m0, n_ep)

        # 1. the data, beyond the committed prefix
        for name in STEP_ARRAYS:
            arr = self._arrays[name]
            arr.resize((n0 + t,) + tuple(arr.shape[1:]))
            values = ep[name] + m0 if name == "audio_index" else ep[name]
            arr[n0 : n0 + t] = values
        au = self._arrays[AUDIO_ARRAY]
        au.resize((au.shape[0], m0 + n_a))
        if n_a:
            au[:, m0 : m0 + n_a] = ep["audio"]
        # 2. the audio boundary and the info (ignored by readers until step 3 commits them)
        aends = g["meta"]["audio_episode_ends"]
        aends.resize((n_ep + 1,))
        aends[n_ep] = m0 + n_a
        info_list = list(self._info) + [ep["info"]]
        g["meta"].attrs["episode_info"] = info_list
        # 3. commit
        self._commit(n_ep, n0 + t)

        self._ends = np.append(self._ends, np.int64(n0 + t))
        self._audio_ends = np.append(self._audio_ends, np.int64(m0 + n_a))
        self._info = info_list
        return n_ep

    def _commit(self, n_ep: int, n_steps: int) -> None:
        """Write episode ``n_ep``'s end: the one write that makes it part of the dataset."""
        ends = self._group["meta"]["episode_ends"]
        ends.resize((n_ep + 1,))
        # a crash between the resize and this write leaves a -1 entry (the fill value): not committed
        ends[n_ep] = n_steps

    def _truncate_tail(self, n0: int, m0: int, n_ep: int) -> None:
        """Drop whatever an interrupted append left beyond the committed episodes."""
        for name in STEP_ARRAYS:
            arr = self._arrays[name]
            if arr.shape[0] != n0:
                arr.resize((n0,) + tuple(arr.shape[1:]))
        au = self._arrays[AUDIO_ARRAY]
        if au.shape[1] != m0:
            au.resize((au.shape[0], m0))
        meta = self._group["meta"]
        for name in ("episode_ends", "audio_episode_ends"):
            if meta[name].shape[0] != n_ep:
                meta[name].resize((n_ep,))
        if len(meta.attrs.get("episode_info", [])) != n_ep:
            meta.attrs["episode_info"] = list(self._info)

    def _validate(self, image, state, action, timestamp, audio, audio_index, info) -> dict:
        where = f"{self.path}: episode {self.num_episodes}"
        image = _as_array(image, "image", where)
        if image.dtype != np.uint8:
            raise DatasetError(
                f"{where}: image must be uint8 RGB in 0..255, got dtype {image.dtype} "
                "(convert floats in [0, 1] with (x * 255).round().astype(np.uint8))"
            )
        if image.ndim != 4 or image.shape[3] != 3:
            raise DatasetError(f"{where}: image must be [T, H, W, 3], got shape {list(image.shape)}")
        t = image.shape[0]
        if t < 1:
            raise DatasetError(f"{where}: an episode needs at least one step, got T=0")
        state = _float_array(state, "state", where, 2, np.float32)
        action = _float_array(action, "action", where, 2, np.float32)
        timestamp = _float_array(timestamp, "timestamp", where, 1, np.float64)
        audio = _float_array(audio, "audio", where, 2, np.float32)
        audio_index = _as_array(audio_index, "audio_index", where)
        if not np.issubdtype(audio_index.dtype, np.integer):
            raise DatasetError(f"{where}: audio_index must be integers (sample indices), got dtype {audio_index.dtype}")
        if audio_index.ndim != 1:
            raise DatasetError(f"{where}: audio_index must be [T], got shape {list(audio_index.shape)}")
        audio_index = audio_index.astype(np.int64)
        for name, arr in (("state", state), ("action", action), ("timestamp", timestamp), ("audio_index", audio_index)):
            if arr.shape[0] != t:
                raise DatasetError(f"{where}: {name} has {arr.shape[0]} steps but image has {t}")
        sh = self._shapes
        if sh.image_shape is not None and tuple(image.shape[1:3]) != sh.image_shape:
            raise DatasetError(
                f"{where}: image is {image.shape[1]}x{image.shape[2]} (HxW) but the dataset's images are "
                f"{sh.image_shape[0]}x{sh.image_shape[1]}"
            )
        for name, arr, want in (("state", state, sh.state_dim), ("action", action, sh.action_dim)):
            if want is not None and arr.shape[1] != want:
                raise DatasetError(f"{where}: {name} has {arr.shape[1]} dims per step, the dataset has {want}")
        if sh.audio_channels is not None and audio.shape[0] != sh.audio_channels:
            raise DatasetError(
                f"{where}: audio has {audio.shape[0]} channels, the dataset has {sh.audio_channels} "
                "(audio is channel-first: [C, n])"
            )
        if t > 1 and not np.all(np.diff(timestamp) > 0):
            k = int(np.argmax(np.diff(timestamp) <= 0))
            raise DatasetError(
                f"{where}: timestamp must be strictly increasing; step {k + 1} ({timestamp[k + 1]!r}) "
                f"follows {timestamp[k]!r}"
            )
        n_a = audio.shape[1]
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
        if info is None:
            info = {}
        if not isinstance(info, dict):
            raise DatasetError(f"{where}: info must be a dict or None, got {type(info).__name__}")
        info = _jsonable(info, f"{where}: info")
        return dict(
            image=image, state=state, action=action, timestamp=timestamp, audio=audio, audio_index=audio_index, info=info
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


@dataclass
class _Shapes:
    image_shape: tuple[int, int] | None
    state_dim: int | None
    action_dim: int | None
    audio_channels: int | None

    @property
    def complete(self) -> bool:
        return None not in (self.image_shape, self.state_dim, self.action_dim, self.audio_channels)

    @classmethod
    def from_args(cls, p: Path, meta: dict, image_shape, state_dim, action_dim, audio_channels) -> _Shapes:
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


def _create_data_arrays(group: Any, sh: _Shapes) -> dict[str, Any]:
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
