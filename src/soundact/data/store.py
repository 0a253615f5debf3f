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

from ..errors import SoundactError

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
_UNWRITTEN = -1
# Target uncompressed chunk size for images: small enough that a 2-step window reads little beyond itself.
_IMAGE_CHUNK_BYTES = 1 << 18
_LOWDIM_CHUNK = 1024
_AUDIO_CHUNK = 1 << 16
_REQUIRED_META = ("control_rate", "audio_rate")
# Group attribute of stores whose writer wrote every chunk, all-fill-value ones included (zarr skips those by
# default, and reads a missing chunk as fill values): in such a store a missing chunk file is always damage.
_ALL_CHUNKS = "every_chunk_written"
_WRITE_ALL = {"write_empty_chunks": True}


class DatasetError(SoundactError, ValueError):
    """A dataset that cannot be read or an episode that cannot be written; the message says where and why."""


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
        overwrite: bool = False,
    ) -> EpisodeStore:
        """Create an empty store at ``path``.

        ``meta`` must give ``control_rate`` (Hz) and ``audio_rate`` (Hz); see the format doc for the rest.
        ``image_shape`` (H, W), ``state_dim``, ``action_dim`` and ``audio_channels`` fix the array shapes now;
        any left out is taken from ``meta`` (``image_size``, ``state_names``, ``action_names``,
        ``audio_channels``) or else from the first appended episode.
        """
        p = Path(path)
        if p.exists() and not overwrite:
            raise DatasetError(f"{p}: already exists (pass overwrite=True to replace it, or open it to append)")
        if not isinstance(meta, dict):
            raise DatasetError(f"{p}: meta must be a dict, got {type(meta).__name__}")
        meta = _jsonable(meta, f"{p}: meta")
        for key in _REQUIRED_META:
            if key not in meta:
                raise DatasetError(f"{p}: meta needs {key!r} (required: {', '.join(_REQUIRED_META)})")
            v = meta[key]
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
                raise DatasetError(f"{p}: meta[{key!r}] must be a positive number, got {v!r}")
        if float(meta["audio_rate"]) != int(meta["audio_rate"]):
            raise DatasetError(f"{p}: meta['audio_rate'] must be a whole number of Hz, got {meta['audio_rate']!r}")
        meta["audio_rate"] = int(meta["audio_rate"])

        shapes = _Shapes.from_args(p, meta, image_shape, state_dim, action_dim, audio_channels)
        zarr = _zarr()
        try:
            group = zarr.open_group(str(p), mode="w" if overwrite else "w-")
        except Exception as exc:  # noqa: BLE001 - re-raised with context
            raise DatasetError(f"{p}: cannot create the store: {exc}") from None
        group.create_group("data")
        mg = group.create_group("meta")
        for name in ("episode_ends", "audio_episode_ends"):
            mg.create_array(name, shape=(0,), dtype="int64", chunks=(_LOWDIM_CHUNK,), fill_value=_UNWRITTEN,
                            config=_WRITE_ALL)
        mg.attrs["episode_info"] = []
        shapes.update_meta(meta)
        group.attrs.update({"format": FORMAT, "version": VERSION, "meta": meta, _ALL_CHUNKS: True})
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
        for key in _REQUIRED_META:
            if key not in meta:
                raise DatasetError(f"{p}: meta lacks {key!r}")
            v = meta[key]  # checked as create() checks them: the rates are read as numbers everywhere
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise DatasetError(f"{p}: meta[{key!r}] must be a positive number, got {v!r}")
        if meta["audio_rate"] != int(meta["audio_rate"]):
            raise DatasetError(f"{p}: meta['audio_rate'] must be a whole number of Hz, got {meta['audio_rate']!r}")
        self._meta = meta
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
            self._arrays[n] = data[n].with_config(_WRITE_ALL)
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
        while k and vals[k - 1] == _UNWRITTEN:
            k -= 1
        vals = vals[:k]
        if np.any(vals == _UNWRITTEN):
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
        return self._read(f"data/{name}", self.array(name), slice(start, stop), self._episodes_at("steps", start, stop))

    def read_audio(self, start: int, stop: int) -> np.ndarray:
        """Samples ``[start, stop)`` of the audio stream, float32 [C, stop - start]."""
        if not 0 <= start <= stop <= self.num_audio_samples:
            raise DatasetError(
                f"{self.path}: audio samples [{start}, {stop}) outside the dataset's {self.num_audio_samples}"
            )
        return self._read(
            "data/audio", self.array(AUDIO_ARRAY), (slice(None), slice(start, stop)), self._episodes_at("audio", start, stop)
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

    def _episodes_at(self, axis: str, start: int, stop: int) -> str:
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
        """Check that the committed data is really on disk, before a long job trusts it.

        zarr reads a chunk whose file is missing as its fill value, so a deleted image or audio chunk would
        train on black frames or silence without a word. This checks that every chunk file the committed
        episodes need exists and (``decode=True``) decodes to its full shape, and, unless ``silent_audio``,
        that no episode's audio is all zeros (what a deleted or never-written audio stream reads as).
        A store written before every chunk was written (no ``every_chunk_written`` attribute) may lack all-zero
        low-dim chunks legitimately; there only image and audio chunks must all exist.
        Raises :class:`DatasetError` naming the array, the chunk file and the episodes it holds.
        Cost: one stat per chunk, plus one read of the whole dataset when decoding.
        """
        if not self.num_episodes:
            return
        strict = bool(self._group.attrs.get(_ALL_CHUNKS, False))
        heard = np.zeros(self.num_episodes, dtype=bool)
        todo: list[tuple[str, Any, int, str]] = [
            (f"meta/{n}", self._group["meta"][n], self.num_episodes, "episodes") for n in ("episode_ends", "audio_episode_ends")
        ]
        todo += [(f"data/{n}", self._arrays[n], self.num_steps, "steps") for n in STEP_ARRAYS]
        todo.append(("data/audio", self._arrays[AUDIO_ARRAY], self.num_audio_samples, "audio"))
        for name, arr, extent, axis in todo:
            for index, coords, (lo, hi) in _chunks_over(arr, extent, axis):
                key = arr.metadata.encode_chunk_key(coords)
                file = self.path / arr.path / key
                where = self._episodes_at(axis, lo, hi) if axis != "episodes" else f"episode ends {lo}-{hi - 1}"
                unit = {"steps": "rows", "audio": "samples", "episodes": "entries"}[axis]
                if not file.is_file() and (strict or name in ("data/image", "data/audio")):
                    raise DatasetError(
                        f"{self.path}: {name}: chunk file {arr.path}/{key} ({unit} {lo}-{hi - 1}, {where}) is missing; zarr would "
                        f"read it as {arr.fill_value} everywhere. Restore it or re-record those episodes"
                    )
                if not decode:
                    continue
                try:
                    block = np.asarray(arr[index])
                except Exception as exc:  # noqa: BLE001 - codec errors of every kind
                    raise DatasetError(
                        f"{self.path}: {name}: chunk file {arr.path}/{key} ({unit} {lo}-{hi - 1}, {where}) cannot be decoded "
                        f"(truncated or corrupt): {type(exc).__name__}: {exc}"
                    ) from None
                if axis == "audio":
                    loud = np.flatnonzero(np.any(block != 0, axis=0)) + lo
                    if loud.size:
                        heard[np.unique(np.searchsorted(self._audio_ends, loud, side="right"))] = True
        if decode and not silent_audio and not heard.all():
            bad = np.flatnonzero(~heard).tolist()
            shown = ", ".join(map(str, bad[:10])) + (" ..." if len(bad) > 10 else "")
            raise DatasetError(
                f"{self.path}: data/audio is all zeros (or empty) in {len(bad)} of {self.num_episodes} episodes ({shown}): "
                "microphones never record exact digital silence for a whole episode, so the audio was lost or never "
                "written. Re-record those episodes (or train a policy without audio)"
            )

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


def _chunks_over(arr: Any, extent: int, axis: str):
    """(index, chunk coords, (lo, hi)) of each chunk of ``arr`` that holds part of the first ``extent`` entries
    along its step axis (axis 0; axis 1 for the channel-first audio). The other axes are whole."""
    ax = 1 if axis == "audio" else 0
    for other in range(arr.ndim):
        if other != ax and arr.shape[other] > arr.chunks[other]:
            raise DatasetError(f"{arr.path}: chunked along axis {other}, which this format never writes")
    size = arr.chunks[ax]
    for k in range(-(-extent // size)):
        lo, hi = k * size, min((k + 1) * size, extent)
        coords = [0] * arr.ndim
        coords[ax] = k
        index = [slice(None)] * arr.ndim
        index[ax] = slice(lo, hi)
        yield tuple(index), tuple(coords), (lo, hi)


def _create_data_arrays(group: Any, sh: _Shapes) -> dict[str, Any]:
    assert sh.image_shape is not None  # the caller checked sh.complete
    h, w = sh.image_shape
    frames = max(1, _IMAGE_CHUNK_BYTES // (h * w * 3))
    specs = {
        "image": ((0, h, w, 3), (frames, h, w, 3)),
        "state": ((0, sh.state_dim), (_LOWDIM_CHUNK, sh.state_dim)),
        "action": ((0, sh.action_dim), (_LOWDIM_CHUNK, sh.action_dim)),
        "timestamp": ((0,), (_LOWDIM_CHUNK,)),
        "audio_index": ((0,), (_LOWDIM_CHUNK,)),
    }
    data = group["data"]
    out = {}
    for name, (shape, chunks) in specs.items():
        out[name] = data.create_array(
            name, shape=shape, dtype=STEP_ARRAYS[name], chunks=chunks, fill_value=0, config=_WRITE_ALL
        )
    out[AUDIO_ARRAY] = data.create_array(
        AUDIO_ARRAY, shape=(sh.audio_channels, 0), dtype="float32", chunks=(sh.audio_channels, _AUDIO_CHUNK),
        fill_value=0, config=_WRITE_ALL,
    )
    return out
