"""Each frame of a LeRobot v3 dataset by its global ``index``: episode, frame, audio end and whether it is a target.

LeRobot's preprocessor hands the policy only ``observation.*``, ``action``, the ``*_is_pad`` flags, ``task``,
``index``, ``task_index`` and ``episode_index`` of a batch: the ``audio_index`` and timestamp columns the audio rules
need (:mod:`.dataset_audio`) do not reach it. So they are read here once, straight from the data parquet files
(only those columns, with pyarrow), and looked up by ``index`` at each step. No LeRobot, no torch.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .dataset_audio import INDEX_COLUMN, TIME_COLUMN, AudioLayout
from .spec_mapping import PluginConfigError

FRAME_COLUMNS = ("index", "episode_index", "frame_index", "timestamp", INDEX_COLUMN, TIME_COLUMN)
INFO_COLUMN = "soundact/info"  # soundact's export: each episode's info (hold_steps among it) as JSON


def _pyarrow():
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise PluginConfigError([("pyarrow", "LeRobot datasets are parquet files: pip install pyarrow")]) from None
    return pq


def _read(paths: list[Path], wanted: tuple[str, ...], needed: tuple[str, ...]) -> dict[str, np.ndarray]:
    pq = _pyarrow()
    parts: dict[str, list[np.ndarray]] = {}
    for path in paths:
        try:
            names = pq.read_schema(path).names
            table = pq.read_table(path, columns=[c for c in wanted if c in names])
        except Exception as exc:  # noqa: BLE001 - pyarrow raises ArrowInvalid, OSError...
            raise PluginConfigError([(str(path), f"cannot be read as parquet: {type(exc).__name__}: {exc}")]) from None
        missing = [c for c in needed if c not in table.column_names]
        if missing:
            raise PluginConfigError([(str(path), f"has no column {', '.join(map(repr, missing))}")])
        for c in table.column_names:
            col = table.column(c).combine_chunks()
            parts.setdefault(c, []).append(np.asarray(col.to_pylist() if c == INFO_COLUMN else col.to_numpy(zero_copy_only=False)))
    return {c: np.concatenate(v) for c, v in parts.items()}


class FrameTable:
    """Per-frame lookups by LeRobot's global ``index``: :meth:`episodes`, :meth:`audio_ends`, :meth:`is_target`."""

    def __init__(self, frames: Mapping[str, np.ndarray], lengths: Mapping[int, int], held: Mapping[int, int],
                 ends: np.ndarray | None):
        index = np.asarray(frames["index"], dtype=np.int64)
        if index.size == 0:
            raise PluginConfigError([("dataset data files", "hold no frames")])
        if index.min() < 0 or len(np.unique(index)) != index.size:
            raise PluginConfigError([("dataset column 'index'", "must hold distinct non-negative frame numbers")])
        self._row = np.full(int(index.max()) + 1, -1, dtype=np.int64)
        self._row[index] = np.arange(index.size)
        self.episode = np.asarray(frames["episode_index"], dtype=np.int64)
        self.frame = np.asarray(frames["frame_index"], dtype=np.int64)
        self.ends = ends
        self.lengths, self.held = dict(lengths), dict(held)

    @classmethod
    def from_dataset(cls, root: str | Path, info: Mapping[str, Any], layout: AudioLayout | None) -> FrameTable:
        """Read the frame columns of every data file and the episodes' metadata under ``root``."""
        root = Path(root)
        data = sorted((root / "data").glob("chunk-*/file-*.parquet"))
        if not data:
            raise PluginConfigError([(str(root / "data"), "no data files (expected chunk-XXX/file-XXX.parquet)")])
        frames = _read(data, FRAME_COLUMNS, ("index", "episode_index", "frame_index"))
        episodes = _read(sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")),
                         ("episode_index", "length", INFO_COLUMN), ("episode_index", "length"))
        lengths = {int(e): int(n) for e, n in zip(episodes["episode_index"], episodes["length"])}
        infos = episodes.get(INFO_COLUMN, [None] * len(lengths))
        held = {int(e): held_steps(int(e), raw, lengths[int(e)]) for e, raw in zip(episodes["episode_index"], infos)}
        ends = layout.frame_ends(frames, float(info["fps"])) if layout is not None else None
        return cls(frames, lengths, held, ends)

    def rows(self, index: np.ndarray) -> np.ndarray:
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        bad = (index < 0) | (index >= self._row.size)
        rows = np.where(bad, -1, self._row[np.clip(index, 0, self._row.size - 1)])
        if (rows < 0).any():
            raise PluginConfigError([("batch 'index'", f"frame {int(index[rows < 0][0])} is not in the dataset's data files")])
        return rows

    def episodes(self, index: np.ndarray) -> np.ndarray:
        return self.episode[self.rows(index)]

    def audio_ends(self, index: np.ndarray) -> np.ndarray:
        """Each frame's window end in its episode's WAV (unclipped); the layout's rule (see :mod:`.dataset_audio`)."""
        if self.ends is None:
            raise PluginConfigError([("dataset audio", "the dataset has no audio layout")])
        return self.ends[self.rows(index)]

    def is_target(self, index: np.ndarray) -> np.ndarray:
        """False for the frames of an episode's held start (its info's ``hold_steps``): ``soundact train`` does not
        train on them either (see ``soundact.data.windows``); their observations stay in the later frames' windows."""
        rows = self.rows(index)
        held = np.array([self.held.get(int(e), 0) for e in self.episode[rows]], dtype=np.int64)
        return self.frame[rows] >= held


def held_steps(episode: int, raw_info: Any, length: int) -> int:
    """An episode's held start, as ``ObservationWindows.held_steps`` reads it from the store: ``hold_steps`` of its
    info (0 when absent), leaving at least the last step as a target."""
    if not raw_info:
        return 0
    try:
        info = json.loads(raw_info) if isinstance(raw_info, str) else raw_info
    except ValueError:
        return 0
    held = info.get("hold_steps", 0) if isinstance(info, dict) else 0
    if isinstance(held, bool) or not isinstance(held, int) or held < 0:
        raise PluginConfigError([(f"episode {episode} {INFO_COLUMN}", f"hold_steps is {held!r}; expected an int >= 0")])
    return min(held, max(length - 1, 0))
