"""The episode store: one zarr (v3) group per dataset, for simulated and real recordings alike.

The layout is fixed by ``docs/dataset-format.md``. In short: per-step arrays at the control rate under
``data/`` (concatenated over episodes), the audio as one continuous channel-first stream ``data/audio``
at its own rate, and the episode boundaries under ``meta/``.

Appending is crash-safe. An episode's data arrays, its audio, ``meta/audio_episode_ends`` and its info
are written first; ``meta/episode_ends`` is written last and is the commit point. A reader only sees
the episodes ``meta/episode_ends`` lists; anything after them (an *orphan tail* left by an interrupted
append) is ignored, and the next append truncates it before writing. zarr's local store writes every
file through a temporary file and a rename, so a single chunk or metadata write is atomic.

Neighbours: :mod:`.layout` (names, chunking, shapes), :mod:`.episode` (what an appended episode must be),
:mod:`.checks` (the rules :meth:`EpisodeStore.verify` checks).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DatasetError
from . import checksums
from .appending import truncate_tail, write_episode_data
from .checks import check_meta_rates
from .episode import Episode, jsonable, validate_episode
from .layout import (
    ALL_CHUNKS,
    AUDIO_ARRAY,
    FORMAT,
    STEP_ARRAYS,
    UNWRITTEN,
    VERSION,
    WRITE_ALL,
    Shapes,
    create_data_arrays,
    create_layout,
)

__all__ = ["AUDIO_ARRAY", "FORMAT", "STEP_ARRAYS", "VERSION", "DatasetError", "Episode", "EpisodeStore"]


def _zarr():
    import zarr  # deferred: importing soundact must stay cheap

    return zarr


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
        meta = jsonable(meta, f"{p}: meta")
        check_meta_rates(p, meta)
        meta["audio_rate"] = int(meta["audio_rate"])

        shapes = Shapes.from_args(p, meta, image_shape, state_dim, action_dim, audio_channels)
        zarr = _zarr()
        try:
            group = zarr.open_group(str(p), mode="w-")
        except Exception as exc:  # noqa: BLE001 - re-raised with context
            raise DatasetError(f"{p}: cannot create the store: {exc}") from None
        create_layout(group, meta, shapes)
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
        """Read the meta and the boundaries, then check that every array covers what they promise."""
        p, g = self.path, self._group
        meta = dict(g.attrs).get("meta")
        if not isinstance(meta, dict):
            raise DatasetError(f"{p}: zarr.json has no 'meta' attribute dict")
        check_meta_rates(p, meta)  # as create() checks them: else every window is nonsense
        self._meta = meta
        n_ep = self._load_boundaries()
        self._load_arrays(n_ep)

    def _load_boundaries(self) -> int:
        """The committed episodes' ends and infos; returns how many there are."""
        p, g = self.path, self._group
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
        self._checksums = checksums.read(g["meta"].attrs.get(checksums.ATTRIBUTE), n_ep, p)
        return n_ep

    def _load_arrays(self, n_ep: int) -> None:
        """The data arrays, each checked to cover the committed episodes; the shapes they fix."""
        p, meta = self.path, self._meta
        ends, audio_ends = self._ends, self._audio_ends
        data = self._group.get("data")
        names = list(STEP_ARRAYS) + [AUDIO_ARRAY]
        present = [n for n in names if data is not None and n in data]
        self._arrays: dict[str, Any] = {}
        if not present:
            if n_ep:
                raise DatasetError(f"{p}: meta/episode_ends lists {n_ep} episodes but there are no data arrays")
            self._shapes = Shapes.from_args(p, meta, None, None, None, None)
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
        self._shapes = Shapes(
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

    def episode_checksums(self, i: int) -> dict[str, str] | None:
        """The digests written with episode ``i`` (:mod:`soundact.data.checksums`); None where none were."""
        j = self._check_index(i)
        entry = None if self._checksums is None else self._checksums[j]
        return None if entry is None else dict(entry)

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
        ep = validate_episode(image=image, state=state, action=action, timestamp=timestamp, audio=audio,
                              audio_index=audio_index, info=info, shapes=self._shapes,
                              where=f"{self.path}: episode {self.num_episodes}")
        g = self._group
        if not self._arrays:
            # shapes were not known at create(): the first episode fixes them
            self._shapes.fill_from(ep)
            self._shapes.update_meta(self._meta)
            g.attrs["meta"] = self._meta
            self._arrays = create_data_arrays(g, self._shapes)

        n_ep = self.num_episodes
        n0, m0 = self.num_steps, self.num_audio_samples
        t, n_a = ep["state"].shape[0], ep["audio"].shape[1]
        self._truncate_tail(n0, m0)

        # 1. the data, beyond the committed prefix
        stored = write_episode_data(self._arrays, ep, n0, m0)
        # 2. the audio boundary, the info and the checksums (ignored by readers until step 3 commits them)
        aends = g["meta"]["audio_episode_ends"]
        aends.resize((n_ep + 1,))
        aends[n_ep] = m0 + n_a
        info_list = list(self._info) + [ep["info"]]
        sums_list = list(self._checksums if self._checksums is not None else [None] * n_ep)
        sums_list.append(checksums.episode_digests(stored))
        g["meta"].attrs.update({"episode_info": info_list, checksums.ATTRIBUTE: sums_list})
        # 3. commit
        self._commit(n_ep, n0 + t)

        self._ends = np.append(self._ends, np.int64(n0 + t))
        self._audio_ends = np.append(self._audio_ends, np.int64(m0 + n_a))
        self._info = info_list
        self._checksums = sums_list
        return n_ep

    def _commit(self, n_ep: int, n_steps: int) -> None:
        """Write episode ``n_ep``'s end: the one write that makes it part of the dataset."""
        ends = self._group["meta"]["episode_ends"]
        ends.resize((n_ep + 1,))
        # a crash between the resize and this write leaves a -1 entry (the fill value): not committed
        ends[n_ep] = n_steps

    def _truncate_tail(self, n0: int, m0: int) -> None:
        """Drop whatever an interrupted append left beyond the committed episodes."""
        truncate_tail(self._group, self._arrays, n0, m0, self._info, self._checksums)
