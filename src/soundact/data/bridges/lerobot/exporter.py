"""A soundact episode store -> a LeRobot v3.0 folder, audio as one WAV per episode: :func:`export_lerobot`."""

from __future__ import annotations

import io
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from ....staging import recover
from ...store import EpisodeStore
from .. import BridgeError, staged_folder
from ..wav import SAMPLE_FORMATS, write_wav
from .v3_layout import (
    AUDIO_INDEX,
    AUDIO_PATTERN,
    CHUNKS_SIZE,
    CODEBASE_VERSION,
    DATA_FILE_MB,
    DATA_PATH,
    DEFAULT_ACTION_KEY,
    DEFAULT_IMAGE_KEY,
    DEFAULT_STATE_KEY,
    EPISODES_PATH,
    EXPORT_AUDIO_DIR,
    INDEX_FEATURES,
    INFO_COLUMN,
    TIME_COLUMN,
    VIDEO_FILE_MB,
    VIDEO_PATH,
    have_av,
    next_file,
    pyarrow_modules,
)

log = logging.getLogger(__name__)

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
IMAGE_STATS_FRAMES = 20  # frames per episode sampled for image statistics (LeRobot samples too)
# the features stats.json describes, by their names here (image, state, action: by their roles)
_STAT_NAMES = ("image", "state", "action", "timestamp", "frame_index", "episode_index", "index", "task_index",
               AUDIO_INDEX, TIME_COLUMN)


def export_lerobot(
    store: EpisodeStore | str | Path,
    out: str | Path,
    *,
    image_key: str = DEFAULT_IMAGE_KEY,
    state_key: str = DEFAULT_STATE_KEY,
    action_key: str = DEFAULT_ACTION_KEY,
    video: bool | None = None,
    codec: str = "libx264",
    pix_fmt: str = "yuv420p",
    crf: int | None = 18,
    audio_format: str = "float32",
    task: str | None = None,
    robot_type: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Write the store as a LeRobot v3.0 dataset folder ``out`` with the audio as ``audio/episode_XXXXXX.wav``.

    ``video`` True: the images as mp4 (PyAV, ``codec`` / ``pix_fmt`` / ``crf``: lossy); False: PNG frames inside the
    data parquet (LeRobot's dtype "image": lossless); None: mp4 when PyAV is installed, else PNG frames. The
    LeRobot ``timestamp`` of frame k is k / fps (LeRobot looks video frames up by it). Every episode gets the task
    ``task`` (default: the store's meta "task", else its folder name). Written to a temporary folder beside
    ``out`` and renamed at the end, so a failure leaves nothing behind.
    """
    pa, pq = pyarrow_modules()
    if not isinstance(store, EpisodeStore):
        store = EpisodeStore.open(store)
    out = Path(out)
    video = _check_export(store, out, image_key, state_key, action_key, video, audio_format, overwrite)
    store.verify(decode=False)  # a missing chunk would read as black frames or silence
    fps = store.control_rate
    if not float(fps).is_integer():
        log.warning("control rate %s Hz is not a whole number; LeRobot expects an integer fps", fps)
    task = task or store.meta.get("task") or store.path.stem
    keys = {"image": image_key, "state": state_key, "action": action_key}
    with staged_folder(out) as tmp:
        tmp.mkdir(parents=True)
        files = _EpisodeFiles(store, tmp, keys, video, codec, pix_fmt, crf, audio_format, (pa, pq))
        episodes = files.write_all()
        for row in episodes:  # episodes metadata, one file (LeRobot itself keeps them in one until 100 MB)
            row["tasks"] = [task]
            row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = 0, 0
        ep_path = tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
        ep_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(episodes), ep_path)
        _write_tasks(tmp / "meta" / "tasks.parquet", [task], pa, pq)
        info = _info(store, keys, video, files.codec_name, files.pix, audio_format, robot_type)
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4))
        named = {image_key: "image", state_key: "state", action_key: "action",
                 **{k: k for k in _STAT_NAMES if k not in ("image", "state", "action")}}
        (tmp / "meta" / "stats.json").write_text(json.dumps(
            {key: files.stats[name].result(image=name == "image") for key, name in named.items()}, indent=4))
    return out


def _check_export(store: EpisodeStore, out: Path, image_key: str, state_key: str, action_key: str,
                  video: bool | None, audio_format: str, overwrite: bool) -> bool:
    """Refuse what cannot be exported before anything is written; returns whether to write mp4."""
    if audio_format not in SAMPLE_FORMATS:
        raise BridgeError(f"audio_format must be one of {', '.join(SAMPLE_FORMATS)}, got {audio_format!r}")
    if not store.num_episodes:
        raise BridgeError(f"{store.path}: the store has no episodes to export")
    keys = {image_key, state_key, action_key}
    reserved = [*INDEX_FEATURES, AUDIO_INDEX, TIME_COLUMN]
    if len(keys) != 3 or keys & set(reserved):
        raise BridgeError(f"feature keys must differ from each other and from {', '.join(reserved)}: "
                          f"got image {image_key!r}, state {state_key!r}, action {action_key!r}")
    if video is None:
        video = have_av()
        if not video:
            log.warning("PyAV (av) is not installed: writing the images as PNG frames in the parquet files, not mp4")
    elif video:
        from ..video import require_av

        require_av()
    recover(out)
    if out.exists() and not overwrite:
        raise BridgeError(f"{out}: already exists (pass overwrite=True / --overwrite to replace it)")
    if out.exists() and not (out / "meta" / "info.json").is_file():
        raise BridgeError(f"{out}: exists and is not a LeRobot dataset folder; refusing to replace it")
    return bool(video)


def _fps_out(fps: float) -> int | float:
    return int(fps) if float(fps).is_integer() else float(fps)


def _info(store: EpisodeStore, keys: dict[str, str], video: bool, codec_name: str, pix: str, audio_format: str,
          robot_type: str | None) -> dict:
    """meta/info.json: LeRobot's entries, plus soundact's audio entry and the store's meta."""
    meta, fps_out = store.meta, _fps_out(store.control_rate)
    assert store.image_shape is not None  # a store with episodes knows its shapes
    h, w = store.image_shape
    image_ft: dict = {"dtype": "video" if video else "image", "shape": [h, w, 3], "names": ["height", "width", "channels"]}
    if video:
        image_ft["info"] = {"video.height": h, "video.width": w, "video.codec": codec_name, "video.pix_fmt": pix,
                            "video.is_depth_map": False, "video.fps": fps_out, "video.channels": 3, "has_audio": False}
    features = {
        keys["image"]: image_ft,
        keys["state"]: {"dtype": "float32", "shape": [store.state_dim], "names": meta.get("state_names")},
        keys["action"]: {"dtype": "float32", "shape": [store.action_dim], "names": meta.get("action_names")},
        **json.loads(json.dumps(INDEX_FEATURES)),
        AUDIO_INDEX: {"dtype": "int64", "shape": [1], "names": None},
        TIME_COLUMN: {"dtype": "float64", "shape": [1], "names": None},
    }
    n_ep = store.num_episodes
    return {
        "codebase_version": CODEBASE_VERSION, "robot_type": robot_type, "total_episodes": n_ep,
        "total_frames": store.num_steps, "total_tasks": 1, "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_MB, "video_files_size_in_mb": VIDEO_FILE_MB, "fps": fps_out,
        "splits": {"train": f"0:{n_ep}"}, "data_path": DATA_PATH, "video_path": VIDEO_PATH if video else None,
        "features": features,
        "audio": {
            "path": f"{EXPORT_AUDIO_DIR}/{AUDIO_PATTERN}", "format": "wav", "sample_format": audio_format,
            "sample_rate": store.audio_rate, "channels": store.audio_channels, "index_column": AUDIO_INDEX,
            "time_column": TIME_COLUMN,
            "mic_layout": meta.get("mic_layout"),
            "note": "soundact: one WAV per episode; audio_index[t] is the first sample (in the episode's WAV) "
                    "after the audio that frame t has heard. LeRobot ignores this entry and the WAV files.",
        },
        "soundact_meta": meta,
    }


class _Stats:
    """min / max / mean / std / count / quantiles of one feature, as LeRobot's meta/stats.json has them."""

    def __init__(self):
        self.parts: list[np.ndarray] = []

    def add(self, values: np.ndarray) -> None:
        self.parts.append(np.asarray(values, dtype=np.float64).reshape(len(values), -1))

    def result(self, image: bool = False) -> dict:
        x = np.concatenate(self.parts) if self.parts else np.zeros((0, 1))
        shape = (-1, 1, 1) if image else (-1,)  # image stats are per channel, shaped (3, 1, 1)
        out = {name: fn(x, axis=0).reshape(shape).tolist()
               for name, fn in (("min", np.min), ("max", np.max), ("mean", np.mean), ("std", np.std))}
        out["count"] = [int(len(x))]
        for q in QUANTILES:
            out[f"q{round(q * 100):02d}"] = np.quantile(x, q, axis=0).reshape(shape).tolist()
        return out


class _EpisodeFiles:
    """The data parquet files, mp4 files and WAVs of every episode, each file rolled over at LeRobot's size."""

    def __init__(self, store: EpisodeStore, root: Path, keys: dict[str, str], video: bool, codec: str, pix_fmt: str,
                 crf: int | None, audio_format: str, pa_pq: tuple[Any, Any]):
        self.store, self.root, self.keys, self.video = store, root, keys, video
        self.codec, self.pix_fmt, self.crf, self.audio_format = codec, pix_fmt, crf, audio_format
        self.pa, self.pq = pa_pq
        self.stats = {k: _Stats() for k in _STAT_NAMES}
        self.codec_name, self.pix = codec, pix_fmt  # what the encoder actually used, once it has been opened
        self._data_at: tuple[int, int] = (0, 0)
        self._data_writer: Any = None  # a pyarrow ParquetWriter
        self._data_bytes = 0
        self._video_at: tuple[int, int] = (0, 0)
        self._video_writer: Any = None  # a VideoWriter

    def write_all(self) -> list[dict]:
        """Every episode; returns the episode rows of meta/episodes."""
        rows, offset = [], 0
        try:
            for e in range(self.store.num_episodes):
                rows.append(self._write_episode(e, offset))
                offset += rows[-1]["length"]
        finally:
            if self._data_writer is not None:
                self._data_writer.close()
            if self._video_writer is not None:
                self._video_writer.close()
        return rows

    def _write_episode(self, e: int, offset: int) -> dict[str, Any]:
        store, fps = self.store, self.store.control_rate
        ep = store.episode(e)
        t = len(ep)
        dev = float(np.max(np.abs(ep.timestamp - ep.timestamp[0] - np.arange(t) / fps)))
        if dev > 1e-3:
            log.warning("episode %d: timestamps are off the %s Hz grid by up to %.4f s; LeRobot's are k / fps", e,
                        fps, dev)
        table = self._episode_table(e, ep, offset)
        self._write_data(table)
        row: dict[str, Any] = {"episode_index": e, "tasks": None, "length": t, "data/chunk_index": self._data_at[0],
                               "data/file_index": self._data_at[1], "dataset_from_index": offset,
                               "dataset_to_index": offset + t}
        if self.video:
            row.update(self._write_video(ep.image))
        row[INFO_COLUMN] = json.dumps(ep.info)
        write_wav(self.root / EXPORT_AUDIO_DIR / AUDIO_PATTERN.format(episode_index=e), ep.audio, store.audio_rate,
                  self.audio_format)
        return row

    def _episode_table(self, e: int, ep: Any, offset: int):
        """The episode's frames as a pyarrow table (one row group of the data file); its statistics added."""
        pa, store, keys, fps = self.pa, self.store, self.keys, self.store.control_rate
        t = len(ep)
        frame_index = np.arange(t, dtype=np.int64)
        columns: dict[str, Any] = {}
        if not self.video:
            columns[keys["image"]] = pa.array(
                [{"bytes": _png(img), "path": f"frame-{k:06d}.png"} for k, img in enumerate(ep.image)],
                type=pa.struct([("bytes", pa.binary()), ("path", pa.string())]),
            )
        columns[keys["state"]] = pa.FixedSizeListArray.from_arrays(pa.array(ep.state.ravel(), pa.float32()), store.state_dim)
        columns[keys["action"]] = pa.FixedSizeListArray.from_arrays(pa.array(ep.action.ravel(), pa.float32()),
                                                                    store.action_dim)
        per_frame = {
            "timestamp": (frame_index / fps).astype(np.float32), "frame_index": frame_index,
            "episode_index": np.full(t, e, np.int64), "index": offset + frame_index,
            "task_index": np.zeros(t, np.int64), AUDIO_INDEX: ep.audio_index,
            TIME_COLUMN: np.asarray(ep.timestamp, np.float64),
        }
        for k, v in per_frame.items():
            columns[k] = pa.array(v)
            self.stats[k].add(v)
        self.stats["state"].add(ep.state)
        self.stats["action"].add(ep.action)
        step = max(1, t // IMAGE_STATS_FRAMES)
        self.stats["image"].add(ep.image[::step, ::4, ::4].reshape(-1, 3) / 255.0)
        return pa.table(columns)

    def _write_data(self, table) -> None:
        if self._data_writer is not None and self._data_bytes + table.nbytes > DATA_FILE_MB * 2**20:
            self._data_writer.close()
            self._data_writer, self._data_at, self._data_bytes = None, next_file(*self._data_at), 0
        if self._data_writer is None:
            path = self.root / DATA_PATH.format(chunk_index=self._data_at[0], file_index=self._data_at[1])
            path.parent.mkdir(parents=True, exist_ok=True)
            self._data_writer = self.pq.ParquetWriter(path, table.schema, compression="snappy")
        self._data_writer.write_table(table)  # one row group per episode
        self._data_bytes += table.nbytes

    def _write_video(self, images: np.ndarray) -> dict[str, Any]:
        """Append the frames to the current mp4; returns the episode row's videos/... entries."""
        from ..video import VideoWriter

        key, fps = self.keys["image"], self.store.control_rate
        if self._video_writer is not None and self._video_writer.size_bytes() > VIDEO_FILE_MB * 2**20:
            self._video_writer.close()
            self._video_writer, self._video_at = None, next_file(*self._video_at)
        if self._video_writer is None:
            h, w = self.store.image_shape or (0, 0)
            vpath = self.root / VIDEO_PATH.format(video_key=key, chunk_index=self._video_at[0],
                                                  file_index=self._video_at[1])
            self._video_writer = VideoWriter(vpath, fps, w, h, codec=self.codec, pix_fmt=self.pix_fmt, crf=self.crf)
            self.codec_name, self.pix = self._video_writer.codec_name, self._video_writer.pix_fmt
        start = self._video_writer.frames / fps
        self._video_writer.write(images)
        return {f"videos/{key}/chunk_index": self._video_at[0], f"videos/{key}/file_index": self._video_at[1],
                f"videos/{key}/from_timestamp": start, f"videos/{key}/to_timestamp": start + len(images) / fps}


def _png(img: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def _write_tasks(path: Path, tasks: list[str], pa, pq) -> None:
    """tasks.parquet as LeRobot writes it with pandas: a task_index column and the task string as the index."""
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.0.0",
    }
    table = table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
    pq.write_table(table, path)
