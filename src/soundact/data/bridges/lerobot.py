"""LeRobotDataset v3.0 <-> soundact episode store, with the audio as one WAV side file per episode.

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

import io
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from ...staging import recover
from ..store import EpisodeStore
from . import BridgeError, staged_folder
from .wav import SAMPLE_FORMATS, read_wav, write_wav

log = logging.getLogger(__name__)

CODEBASE_VERSION = "v3.0"
IMAGE_PREFIX = "observation.images."
DEFAULT_IMAGE_KEY = IMAGE_PREFIX + "wrist"
DEFAULT_STATE_KEY = "observation.state"
DEFAULT_ACTION_KEY = "action"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
CHUNKS_SIZE = 1000  # files per chunk folder
DATA_FILE_MB = 100
VIDEO_FILE_MB = 200
AUDIO_INDEX = "audio_index"
# the store's own timestamps, per frame: LeRobot's `timestamp` must be k / fps (it looks video frames up by it), so
# an episode that starts at 0.5 s, or steps off the grid, is carried here
TIME_COLUMN = "soundact.timestamp"
AUDIO_PATTERN = "episode_{episode_index:06d}.wav"
EXPORT_AUDIO_DIR = "audio"
INFO_COLUMN = "soundact/info"
# LeRobot's per-frame bookkeeping features (lerobot.utils.constants.DEFAULT_FEATURES)
INDEX_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
_QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
_IMAGE_STATS_FRAMES = 20  # frames per episode sampled for image statistics (LeRobot samples too)


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise BridgeError("LeRobot datasets are parquet files: pip install pyarrow (or 'soundact[bridges]')") from None
    return pa, pq


def _next_file(chunk: int, file: int) -> tuple[int, int]:
    return (chunk + 1, 0) if file == CHUNKS_SIZE - 1 else (chunk, file + 1)


def _have_av() -> bool:
    try:
        import av  # noqa: F401
    except ImportError:
        return False
    return True


# ---------------------------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------------------------
class LeRobotDataset:
    """A LeRobot v3.0 dataset folder, read with pyarrow: its info, tasks and episode rows, and each episode's frames."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        info_path = self.root / "meta" / "info.json"
        if not self.root.is_dir():
            raise BridgeError(f"{self.root}: no such LeRobot dataset folder")
        if not info_path.is_file():
            raise BridgeError(f"{info_path}: missing; a LeRobot dataset folder has meta/info.json")
        try:
            info = json.loads(info_path.read_text())
        except (OSError, ValueError) as exc:
            raise BridgeError(f"{info_path}: not valid JSON: {exc}") from None
        if not isinstance(info, dict):
            raise BridgeError(f"{info_path}: must hold a JSON object, got {type(info).__name__}")
        self.info_path = info_path
        version = info.get("codebase_version")
        if version != CODEBASE_VERSION:
            hint = (" (convert it with LeRobot's convert_dataset_v21_to_v30 script first)"
                    if isinstance(version, str) and version.startswith("v2") else "")
            raise BridgeError(
                f"{info_path}: codebase_version is {version!r}; this reader supports {CODEBASE_VERSION!r} only{hint}"
            )
        for key in ("fps", "features", "data_path"):
            if key not in info:
                raise BridgeError(f"{info_path}: missing key {key!r}")
        fps = info["fps"]
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not math.isfinite(fps) or fps <= 0:
            raise BridgeError(f"{info_path}: fps must be a positive number, got {fps!r}")
        if not isinstance(info["features"], dict):
            raise BridgeError(f"{info_path}: features must be an object, got {type(info['features']).__name__}")
        for key, ft in info["features"].items():
            if not isinstance(ft, dict) or "dtype" not in ft or "shape" not in ft:
                raise BridgeError(f"{info_path}: features[{key!r}] needs 'dtype' and 'shape', got {ft!r}")
        self.info = info
        self.fps = float(fps)
        self.features: dict[str, dict] = info["features"]
        self.episodes = self._load_episodes()
        self.tasks = self._load_tasks()
        self._data_cache: tuple[Path, Any] | None = None

    # -- metadata ---------------------------------------------------------------------------------------------
    def _load_episodes(self) -> list[dict]:
        pa, pq = _pyarrow()
        folder = self.root / "meta" / "episodes"
        files = sorted(folder.glob("chunk-*/file-*.parquet"))
        if not files:
            raise BridgeError(f"{folder}: no episode metadata (expected chunk-XXX/file-XXX.parquet files)")
        rows: list[dict] = []
        for f in files:
            try:
                schema = pq.read_schema(f)
                cols = [c for c in schema.names if not c.startswith("stats/")]
                rows += pq.read_table(f, columns=cols).to_pylist()
            except Exception as exc:  # noqa: BLE001 - pyarrow raises ArrowInvalid, OSError...
                raise BridgeError(f"{f}: cannot be read as parquet: {type(exc).__name__}: {exc}") from None
        need = ("episode_index", "length", "dataset_from_index", "dataset_to_index", "data/chunk_index", "data/file_index")
        for r in rows:
            missing = [k for k in need if r.get(k) is None]
            if missing:
                raise BridgeError(f"{folder}: episode row {r.get('episode_index')!r} lacks column(s) {', '.join(missing)}")
        rows.sort(key=lambda r: int(r["episode_index"]))
        idx = [int(r["episode_index"]) for r in rows]
        if idx != list(range(len(idx))):
            raise BridgeError(f"{folder}: episode_index values must be 0..{len(idx) - 1}, got {idx[:20]}")
        return rows

    def _load_tasks(self) -> dict[int, str]:
        _, pq = _pyarrow()
        path = self.root / "meta" / "tasks.parquet"
        if not path.is_file():
            return {}
        try:
            table = pq.read_table(path)
        except Exception as exc:  # noqa: BLE001
            raise BridgeError(f"{path}: cannot be read as parquet: {type(exc).__name__}: {exc}") from None
        names = [n for n in table.column_names if n != "task_index"]
        if "task_index" not in table.column_names or not names:
            raise BridgeError(f"{path}: expected columns task_index and task, got {table.column_names}")
        # the task string is pandas' index: 'task', or '__index_level_0__' when the index had no name
        col = "task" if "task" in names else names[0]
        return {int(i): str(t) for i, t in zip(table.column("task_index").to_pylist(), table.column(col).to_pylist())}

    def feature(self, key: str, role: str, kinds: tuple[str, ...] | None = None) -> dict:
        if key not in self.features:
            known = ", ".join(self.features)
            raise BridgeError(f"{self.info_path}: no feature {key!r} for the {role} (features: {known})")
        ft = self.features[key]
        if kinds is not None and ft["dtype"] not in kinds:
            raise BridgeError(
                f"{self.info_path}: feature {key!r} (the {role}) has dtype {ft['dtype']!r}, expected {' or '.join(kinds)}"
            )
        return ft

    def camera_keys(self) -> list[str]:
        return [k for k, ft in self.features.items() if ft.get("dtype") in ("video", "image")]

    def image_hw(self, key: str) -> tuple[int, int]:
        ft = self.features[key]
        shape, names = list(ft["shape"]), ft.get("names") or []
        if len(shape) != 3:
            raise BridgeError(f"{self.info_path}: feature {key!r} must have a 3-d shape, got {shape}")
        if names and names[0] in ("channel", "channels"):
            return int(shape[1]), int(shape[2])
        return int(shape[0]), int(shape[1])

    # -- frames -----------------------------------------------------------------------------------------------
    def _data_table(self, ep: dict):
        _, pq = _pyarrow()
        template = self.info["data_path"]
        try:
            path = self.root / template.format(chunk_index=int(ep["data/chunk_index"]), file_index=int(ep["data/file_index"]))
        except (KeyError, IndexError, ValueError) as exc:
            raise BridgeError(f"{self.info_path}: data_path {template!r} cannot be filled in: {exc}") from None
        if self._data_cache is None or self._data_cache[0] != path:
            if not path.is_file():
                raise BridgeError(f"episode {ep['episode_index']}: data file {path} does not exist")
            try:
                self._data_cache = (path, pq.read_table(path))
            except Exception as exc:  # noqa: BLE001
                raise BridgeError(f"{path}: cannot be read as parquet: {type(exc).__name__}: {exc}") from None
        return self._data_cache

    def episode_rows(self, i: int):
        """(data file path, the episode's rows sorted by frame_index)."""
        import pyarrow.compute as pc

        ep = self.episodes[i]
        path, table = self._data_table(ep)
        for col in ("episode_index", "frame_index"):
            if col not in table.column_names:
                raise BridgeError(f"{path}: no column {col!r}")
        rows = table.filter(pc.equal(table.column("episode_index"), i))
        rows = rows.take(pc.sort_indices(rows.column("frame_index")))
        if rows.num_rows != int(ep["length"]):
            raise BridgeError(
                f"{path}: episode {i} has {rows.num_rows} rows, but meta/episodes says its length is {ep['length']}"
            )
        if rows.num_rows == 0:
            raise BridgeError(f"{path}: episode {i} has no frames")
        return path, rows

    def column(self, path: Path, rows, key: str, width: int) -> np.ndarray:
        """A numeric feature's values as float [T, width] (fixed-size lists, lists or plain scalars)."""
        import pyarrow as pa

        if key not in rows.column_names:
            raise BridgeError(f"{path}: no column {key!r} (columns: {', '.join(rows.column_names)})")
        col = rows.column(key).combine_chunks()
        if col.null_count:
            raise BridgeError(f"{path}: column {key!r} has {col.null_count} missing values")
        if pa.types.is_list(col.type) or pa.types.is_large_list(col.type) or pa.types.is_fixed_size_list(col.type):
            flat = col.flatten()
            if flat.null_count:
                raise BridgeError(f"{path}: column {key!r} has missing entries")
            values = flat.to_numpy(zero_copy_only=False)
        else:
            values = col.to_numpy(zero_copy_only=False)
        if values.dtype.kind not in "biuf":
            raise BridgeError(f"{path}: column {key!r} holds {col.type} values, expected numbers (info.json's "
                              f"feature says dtype {self.features.get(key, {}).get('dtype')!r})")
        if values.size != rows.num_rows * width:
            raise BridgeError(
                f"{path}: column {key!r} holds {values.size // max(rows.num_rows, 1)} values per frame, "
                f"info.json's shape says {width}"
            )
        return values.reshape(rows.num_rows, width)

    def images(self, i: int, key: str, path: Path, rows, timestamps: np.ndarray) -> np.ndarray:
        ft = self.features[key]
        where = f"episode {i}, feature {key!r}"
        if ft["dtype"] == "image":
            return self._png_images(path, rows, key, where)
        from .video import read_frames

        ep = self.episodes[i]
        need = [f"videos/{key}/{c}" for c in ("chunk_index", "file_index", "from_timestamp")]
        missing = [c for c in need if ep.get(c) is None]
        if missing:
            raise BridgeError(f"{self.root / 'meta' / 'episodes'}: episode {i} lacks column(s) {', '.join(missing)}")
        template = self.info.get("video_path")
        if not template:
            raise BridgeError(f"{self.info_path}: feature {key!r} is a video but video_path is {template!r}")
        video = self.root / template.format(
            video_key=key, chunk_index=int(ep[need[0]]), file_index=int(ep[need[1]])
        )
        return read_frames(video, float(ep[need[2]]) + timestamps, self.fps, where)

    def _png_images(self, path: Path, rows, key: str, where: str) -> np.ndarray:
        from PIL import Image

        if key not in rows.column_names:
            raise BridgeError(f"{path}: no column {key!r} for the images")
        out = []
        for k, cell in enumerate(rows.column(key).to_pylist()):
            data = cell.get("bytes") if isinstance(cell, dict) else None
            rel = cell.get("path") if isinstance(cell, dict) else None
            try:
                if data is None:
                    if not rel or not (self.root / rel).is_file():
                        raise BridgeError(f"{path}: {where}, frame {k}: no image bytes and no file at {rel!r}")
                    data = (self.root / rel).read_bytes()
                out.append(np.asarray(Image.open(io.BytesIO(data)).convert("RGB")))
            except BridgeError:
                raise
            except Exception as exc:  # noqa: BLE001 - PIL's UnidentifiedImageError and friends
                raise BridgeError(f"{path}: {where}, frame {k}: the image cannot be decoded: {exc}") from None
        return np.stack(out)


def import_lerobot(
    root: str | Path,
    out: str | Path,
    *,
    audio_dir: str | Path | None = None,
    audio_pattern: str | None = None,
    audio_offset: float | None = None,
    image_key: str | None = None,
    state_key: str = DEFAULT_STATE_KEY,
    action_key: str = DEFAULT_ACTION_KEY,
    overwrite: bool = False,
) -> EpisodeStore:
    """Import the LeRobot v3.0 dataset at ``root`` into a new episode store at ``out``.

    ``image_key`` defaults to the first ``observation.images.*`` feature (video or image). The audio of episode i is
    ``audio_dir / audio_pattern.format(episode_index=i)`` (``{index}`` works too), a WAV file whose sample 0 is at
    ``audio_offset`` seconds of the episode's time (default 0: the first frame); every episode needs one, all at one
    rate and channel count. A dataset exported by soundact names its own audio in info.json (then ``audio_dir`` may
    be left out) and keeps each frame's ``audio_index`` and the store's own timestamps: both are used as they are,
    so export -> import gives back every array, unless ``audio_offset`` is given (then the indices are computed
    from the timestamps, as for any LeRobot dataset). Raises :class:`BridgeError` naming the file and
    field. The store is written beside ``out`` and moved there when complete, so a failure leaves nothing behind
    and, with ``overwrite``, the existing store untouched.
    """
    ds = LeRobotDataset(root)
    out = Path(out)
    if image_key is None:
        cams = [k for k in ds.camera_keys() if k.startswith(IMAGE_PREFIX)] or ds.camera_keys()
        if not cams:
            raise BridgeError(f"{ds.info_path}: no image or video feature (features: {', '.join(ds.features)})")
        image_key = cams[0]
    ds.feature(image_key, "image", ("video", "image"))
    dims = {}
    for key, role in ((state_key, "state"), (action_key, "action")):
        ft = ds.feature(key, role)
        if ft["dtype"] in ("video", "image", "string") or len(ft["shape"]) != 1:
            raise BridgeError(
                f"{ds.info_path}: feature {key!r} (the {role}) must be numeric with a 1-d shape, "
                f"got dtype {ft['dtype']!r} shape {list(ft['shape'])}"
            )
        dims[role] = int(ft["shape"][0])
    h, w = ds.image_hw(image_key)

    ours = ds.info.get("audio") if isinstance(ds.info.get("audio"), dict) else None
    if audio_dir is None:
        if ours is None or "path" not in ours:
            raise BridgeError(
                f"{ds.root}: LeRobot datasets carry no audio; give the folder of per-episode WAV files (audio_dir, "
                f"--audio-dir) and their name pattern (default {AUDIO_PATTERN!r})"
            )
        audio_template = str(ds.root / ours["path"])
    else:
        audio_template = str(Path(audio_dir) / (audio_pattern or AUDIO_PATTERN))
    audio_files = []
    for i in range(len(ds.episodes)):
        try:
            audio_files.append(Path(audio_template.format(episode_index=i, index=i)))
        except (KeyError, IndexError, ValueError) as exc:
            raise BridgeError(
                f"audio pattern {audio_template!r} cannot be filled in ({type(exc).__name__}: {exc}); "
                "use {episode_index}, e.g. episode_{episode_index:06d}.wav"
            ) from None
    missing = [(i, p) for i, p in enumerate(audio_files) if not p.is_file()]
    if missing:
        shown = "; ".join(f"episode {i}: {p}" for i, p in missing[:5]) + (" ..." if len(missing) > 5 else "")
        raise BridgeError(f"{len(missing)} of {len(audio_files)} episodes have no audio file ({shown})")
    if audio_offset is not None and not math.isfinite(audio_offset):
        raise BridgeError(f"audio_offset must be a finite number of seconds, got {audio_offset!r}")
    use_index_column = ours is not None and ours.get("index_column") == AUDIO_INDEX and audio_offset is None
    time_column = ours.get("time_column") if ours is not None else None
    offset_s = 0.0 if audio_offset is None else float(audio_offset)

    meta = dict(ds.info.get("soundact_meta") or {}) if isinstance(ds.info.get("soundact_meta"), dict) else {}
    for k in ("image_size", "audio_channels"):  # the store derives these from the arrays
        meta.pop(k, None)
    meta.update(control_rate=ds.fps, source=meta.get("source", "lerobot"))
    for key, role in ((state_key, "state_names"), (action_key, "action_names")):
        names = _names(ds.features[key].get("names"), dims[role.split("_")[0]])
        if names is not None:
            meta[role] = names
        elif role in meta and len(meta[role]) != dims[role.split("_")[0]]:
            meta.pop(role)
    meta["imported_from"] = {
        "format": "lerobot", "codebase_version": CODEBASE_VERSION, "root": str(ds.root),
        "robot_type": ds.info.get("robot_type"), "image_key": image_key, "state_key": state_key,
        "action_key": action_key, "audio": audio_template, "audio_offset_s": audio_offset,
    }

    recover(out)  # a replacement killed half-way put back first, so the checks below see what the user has
    if out.exists() and not overwrite:
        raise BridgeError(f"{out}: already exists (pass overwrite=True / --overwrite to replace it)")
    if out.exists() and not (out / "zarr.json").is_file():
        raise BridgeError(f"{out}: exists and is not a soundact store (no zarr.json); refusing to replace it")
    store = None
    # written beside ``out`` and swapped in once whole: a failure at any episode leaves an existing store as it was
    with staged_folder(out) as tmp:
        for i in range(len(ds.episodes)):
            where = f"episode {i}"
            rate, audio = read_wav(audio_files[i], where)
            if store is None:
                meta["audio_rate"] = rate
                store = EpisodeStore.create(tmp, meta, image_shape=(h, w), state_dim=dims["state"],
                                            action_dim=dims["action"], audio_channels=audio.shape[0])
            if use_index_column and ours is not None and ours.get("sample_rate") not in (None, rate):
                raise BridgeError(
                    f"{where}: audio file {audio_files[i]} is at {rate} Hz, the exported audio_index counts samples at "
                    f"{ours.get('sample_rate')} Hz; give --audio-offset to compute the indices for these files"
                )
            if rate != store.audio_rate:
                raise BridgeError(f"{where}: audio file {audio_files[i]} is at {rate} Hz, the earlier ones at {store.audio_rate} Hz")
            if audio.shape[0] != store.audio_channels:
                raise BridgeError(
                    f"{where}: audio file {audio_files[i]} has {audio.shape[0]} channels, the earlier ones {store.audio_channels}"
                )
            path, rows = ds.episode_rows(i)
            grid = rows.column("frame_index").to_numpy().astype(np.float64) / ds.fps
            ts = ds.column(path, rows, "timestamp", 1)[:, 0].astype(np.float64) if "timestamp" in rows.column_names else grid
            # LeRobot's timestamps are float32 k / fps: take the exact grid value where they are on it, so that the
            # audio index below does not shift by a sample through float32 rounding
            ts = np.where(np.abs(ts - grid) < 1e-4, grid, ts)
            images = ds.images(i, image_key, path, rows, ts)
            if time_column and time_column in rows.column_names:
                ts = ds.column(path, rows, time_column, 1)[:, 0].astype(np.float64)  # the store's own timestamps
            if images.shape[1:3] != (h, w):
                raise BridgeError(
                    f"{where}: feature {image_key!r} frames are {images.shape[1]}x{images.shape[2]} (HxW), "
                    f"info.json's shape says {h}x{w}"
                )
            n = audio.shape[1]
            if use_index_column and AUDIO_INDEX in rows.column_names:
                audio_index = ds.column(path, rows, AUDIO_INDEX, 1)[:, 0].astype(np.int64)
            else:
                # the first sample at or after each frame's time (what step t has heard ends there)
                audio_index = np.clip(np.ceil((ts - offset_s) * rate - 1e-6), 0, n).astype(np.int64)
            ep = ds.episodes[i]
            info = _episode_info(ep)
            info.update(lerobot_episode_index=i, tasks=list(ep.get("tasks") or []))
            store.append_episode(
                image=images,
                state=ds.column(path, rows, state_key, dims["state"]).astype(np.float32),
                action=ds.column(path, rows, action_key, dims["action"]).astype(np.float32),
                timestamp=ts, audio=audio, audio_index=audio_index, info=info,
            )
        if store is None:
            raise BridgeError(f"{ds.root}: the dataset has no episodes")
    return EpisodeStore.open(out)


def _names(names: Any, dim: int) -> list[str] | None:
    """A feature's names as a flat list of ``dim`` strings (LeRobot has lists and {"motors": [...]} dicts)."""
    if isinstance(names, dict) and len(names) == 1:
        names = next(iter(names.values()))
    if isinstance(names, list) and len(names) == dim and all(isinstance(n, str) for n in names):
        return list(names)
    return None


def _episode_info(ep: dict) -> dict:
    raw = ep.get(INFO_COLUMN)
    if not raw:
        return {}
    try:
        info = json.loads(raw)
    except ValueError:
        return {}
    return info if isinstance(info, dict) else {}


# ---------------------------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------------------------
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
        for q in _QUANTILES:
            out[f"q{round(q * 100):02d}"] = np.quantile(x, q, axis=0).reshape(shape).tolist()
        return out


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
    pa, pq = _pyarrow()
    if not isinstance(store, EpisodeStore):
        store = EpisodeStore.open(store)
    out = Path(out)
    if audio_format not in SAMPLE_FORMATS:
        raise BridgeError(f"audio_format must be one of {', '.join(SAMPLE_FORMATS)}, got {audio_format!r}")
    if not store.num_episodes:
        raise BridgeError(f"{store.path}: the store has no episodes to export")
    keys = {image_key, state_key, action_key}
    if len(keys) != 3 or keys & {*INDEX_FEATURES, AUDIO_INDEX, TIME_COLUMN}:
        raise BridgeError(f"feature keys must differ from each other and from {', '.join([*INDEX_FEATURES, AUDIO_INDEX, TIME_COLUMN])}: "
                          f"got image {image_key!r}, state {state_key!r}, action {action_key!r}")
    if video is None:
        video = _have_av()
        if not video:
            log.warning("PyAV (av) is not installed: writing the images as PNG frames in the parquet files, not mp4")
    elif video:
        from .video import require_av

        require_av()
    recover(out)
    if out.exists() and not overwrite:
        raise BridgeError(f"{out}: already exists (pass overwrite=True / --overwrite to replace it)")
    if out.exists() and not (out / "meta" / "info.json").is_file():
        raise BridgeError(f"{out}: exists and is not a LeRobot dataset folder; refusing to replace it")
    store.verify(decode=False)  # a missing chunk would read as black frames or silence

    fps = store.control_rate
    fps_out: int | float = int(fps) if float(fps).is_integer() else float(fps)
    if not float(fps).is_integer():
        log.warning("control rate %s Hz is not a whole number; LeRobot expects an integer fps", fps)
    meta = store.meta
    task = task or meta.get("task") or store.path.stem
    assert store.image_shape is not None  # a store with episodes knows its shapes
    h, w = store.image_shape
    with staged_folder(out) as tmp:
        tmp.mkdir(parents=True)
        episodes, stats, (codec_name, pix) = _write_episodes(
            store, tmp, image_key, state_key, action_key, video, codec, pix_fmt, crf, audio_format, fps, (pa, pq))
        n_ep, n_frames = store.num_episodes, store.num_steps
        # episodes metadata, one file (LeRobot itself keeps them in one until 100 MB)
        for row in episodes:
            row["tasks"] = [task]
            row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = 0, 0
        ep_path = tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
        ep_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(episodes), ep_path)
        _write_tasks(tmp / "meta" / "tasks.parquet", [task], pa, pq)

        image_ft: dict = {"dtype": "video" if video else "image", "shape": [h, w, 3], "names": ["height", "width", "channels"]}
        if video:
            image_ft["info"] = {"video.height": h, "video.width": w, "video.codec": codec_name, "video.pix_fmt": pix,
                                "video.is_depth_map": False, "video.fps": fps_out, "video.channels": 3, "has_audio": False}
        features = {
            image_key: image_ft,
            state_key: {"dtype": "float32", "shape": [store.state_dim], "names": meta.get("state_names")},
            action_key: {"dtype": "float32", "shape": [store.action_dim], "names": meta.get("action_names")},
            **json.loads(json.dumps(INDEX_FEATURES)),
            AUDIO_INDEX: {"dtype": "int64", "shape": [1], "names": None},
            TIME_COLUMN: {"dtype": "float64", "shape": [1], "names": None},
        }
        info = {
            "codebase_version": CODEBASE_VERSION, "robot_type": robot_type, "total_episodes": n_ep,
            "total_frames": n_frames, "total_tasks": 1, "chunks_size": CHUNKS_SIZE,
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
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4))
        named = {image_key: "image", state_key: "state", action_key: "action", "timestamp": "timestamp",
                 "frame_index": "frame_index", "episode_index": "episode_index", "index": "index",
                 "task_index": "task_index", AUDIO_INDEX: AUDIO_INDEX, TIME_COLUMN: TIME_COLUMN}
        (tmp / "meta" / "stats.json").write_text(json.dumps(
            {key: stats[name].result(image=name == "image") for key, name in named.items()}, indent=4))
    return out


def _write_episodes(store, root, image_key, state_key, action_key, video, codec, pix_fmt, crf, audio_format, fps, pa_pq):
    """Data parquet files, mp4 files and WAVs of every episode; returns (episode rows, stats, (codec, pix_fmt))."""
    pa, pq = pa_pq
    stats = {k: _Stats() for k in ("image", "state", "action", "timestamp", "frame_index", "episode_index", "index",
                                   "task_index", AUDIO_INDEX, TIME_COLUMN)}
    rows: list[dict] = []
    data_at, data_writer, data_bytes = (0, 0), None, 0
    video_at, video_writer = (0, 0), None
    codec_name, pix = codec, pix_fmt
    h, w = store.image_shape
    offset = 0
    try:
        for e in range(store.num_episodes):
            ep = store.episode(e)
            t = len(ep)
            frame_index = np.arange(t, dtype=np.int64)
            timestamp = (frame_index / fps).astype(np.float32)
            grid = ep.timestamp - ep.timestamp[0]
            dev = float(np.max(np.abs(grid - frame_index / fps)))
            if dev > 1e-3:
                log.warning("episode %d: timestamps are off the %s Hz grid by up to %.4f s; LeRobot's are k / fps", e,
                            fps, dev)
            columns: dict[str, Any] = {}
            if not video:
                columns[image_key] = pa.array(
                    [{"bytes": _png(img), "path": f"frame-{k:06d}.png"} for k, img in enumerate(ep.image)],
                    type=pa.struct([("bytes", pa.binary()), ("path", pa.string())]),
                )
            columns[state_key] = pa.FixedSizeListArray.from_arrays(pa.array(ep.state.ravel(), pa.float32()), store.state_dim)
            columns[action_key] = pa.FixedSizeListArray.from_arrays(pa.array(ep.action.ravel(), pa.float32()), store.action_dim)
            per_frame = {
                "timestamp": timestamp, "frame_index": frame_index, "episode_index": np.full(t, e, np.int64),
                "index": offset + frame_index, "task_index": np.zeros(t, np.int64), AUDIO_INDEX: ep.audio_index,
                TIME_COLUMN: np.asarray(ep.timestamp, np.float64),
            }
            for k, v in per_frame.items():
                columns[k] = pa.array(v)
                stats[k].add(v)
            stats["state"].add(ep.state)
            stats["action"].add(ep.action)
            step = max(1, t // _IMAGE_STATS_FRAMES)
            stats["image"].add(ep.image[::step, ::4, ::4].reshape(-1, 3) / 255.0)
            table = pa.table(columns)

            if data_writer is not None and data_bytes + table.nbytes > DATA_FILE_MB * 2**20:
                data_writer.close()
                data_writer, data_at, data_bytes = None, _next_file(*data_at), 0
            if data_writer is None:
                path = root / DATA_PATH.format(chunk_index=data_at[0], file_index=data_at[1])
                path.parent.mkdir(parents=True, exist_ok=True)
                data_writer = pq.ParquetWriter(path, table.schema, compression="snappy")
            data_writer.write_table(table)  # one row group per episode
            data_bytes += table.nbytes
            row: dict[str, Any] = {"episode_index": e, "tasks": None, "length": t, "data/chunk_index": data_at[0],
                   "data/file_index": data_at[1], "dataset_from_index": offset, "dataset_to_index": offset + t}

            if video:
                from .video import VideoWriter

                if video_writer is not None and video_writer.size_bytes() > VIDEO_FILE_MB * 2**20:
                    video_writer.close()
                    video_writer, video_at = None, _next_file(*video_at)
                if video_writer is None:
                    vpath = root / VIDEO_PATH.format(video_key=image_key, chunk_index=video_at[0], file_index=video_at[1])
                    video_writer = VideoWriter(vpath, fps, w, h, codec=codec, pix_fmt=pix_fmt, crf=crf)
                    codec_name, pix = video_writer.codec_name, video_writer.pix_fmt
                start = video_writer.frames / fps
                video_writer.write(ep.image)
                row.update({f"videos/{image_key}/chunk_index": video_at[0], f"videos/{image_key}/file_index": video_at[1],
                            f"videos/{image_key}/from_timestamp": start, f"videos/{image_key}/to_timestamp": start + t / fps})
            row[INFO_COLUMN] = json.dumps(ep.info)
            rows.append(row)
            write_wav(root / EXPORT_AUDIO_DIR / AUDIO_PATTERN.format(episode_index=e), ep.audio, store.audio_rate, audio_format)
            offset += t
    finally:
        if data_writer is not None:
            data_writer.close()
        if video_writer is not None:
            video_writer.close()
    return rows, stats, (codec_name, pix)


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
