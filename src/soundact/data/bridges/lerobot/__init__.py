"""LeRobotDataset v3.0 <-> soundact episode store, with the audio as one WAV side file per episode.

:mod:`.reader` reads a folder (:class:`LeRobotFolder`), :mod:`.importer` and :mod:`.exporter` convert, and
:mod:`.v3_layout` holds the layout's names.

The v3.0 layout, as LeRobot (``lerobot.datasets``, codebase version "v3.0") writes it::

    meta/info.json                  codebase_version, fps, features {key: {dtype, shape, names, info?}},
                                    data_path / video_path templates, chunks_size, totals, splits
    meta/tasks.parquet              task_index, task (the pandas index)
    meta/episodes/chunk-000/file-000.parquet
                                    one row per episode: episode_index, tasks, length, dataset_from_index,
                                    dataset_to_index, data/chunk_index, data/file_index, videos/<key>/chunk_index,
                                    videos/<key>/file_index, videos/<key>/from_timestamp, videos/<key>/to_timestamp,
                                    meta/episodes/chunk_index, meta/episodes/file_index (and stats/... columns)
    meta/stats.json                 per-feature min, max, mean, std, count, q01 ... q99
    data/chunk-000/file-000.parquet one row per frame, many episodes per file: the non-video features,
                                    timestamp, frame_index, episode_index, index, task_index; a feature of dtype
                                    "image" is a struct {bytes: PNG, path} column
    videos/<key>/chunk-000/file-000.mp4
                                    a camera's frames, many episodes per file; frame t of an episode is at
                                    from_timestamp + timestamp[t]

soundact adds, and LeRobot ignores: ``audio/episode_000000.wav`` (one WAV per episode), an ``audio_index`` int64
column (per frame, local to the episode's WAV: the first sample after the audio step t hears), and two top-level
info.json entries, ``audio`` (the file pattern, rate, channels) and ``soundact_meta`` (the store's meta). They are
top-level keys, not features: LeRobot builds a parquet column type from every feature's dtype, and "audio" is none.
"""

from __future__ import annotations

from .exporter import export_lerobot
from .importer import import_lerobot
from .reader import LeRobotFolder
from .v3_layout import (
    AUDIO_INDEX,
    AUDIO_PATTERN,
    CODEBASE_VERSION,
    DEFAULT_ACTION_KEY,
    DEFAULT_IMAGE_KEY,
    DEFAULT_STATE_KEY,
    EXPORT_AUDIO_DIR,
    IMAGE_PREFIX,
    TIME_COLUMN,
)

__all__ = ["AUDIO_INDEX", "AUDIO_PATTERN", "CODEBASE_VERSION", "DEFAULT_ACTION_KEY", "DEFAULT_IMAGE_KEY",
           "DEFAULT_STATE_KEY", "EXPORT_AUDIO_DIR", "IMAGE_PREFIX", "TIME_COLUMN", "LeRobotFolder", "export_lerobot",
           "import_lerobot"]
