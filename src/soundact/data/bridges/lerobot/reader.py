"""Reading a LeRobot v3.0 folder: :class:`LeRobotFolder`."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .. import BridgeError
from .v3_layout import CODEBASE_VERSION, pyarrow_modules

MAX_FPS = 1000  # the store's own limit on the control rate


class LeRobotFolder:
    """A LeRobot v3.0 dataset folder, read with pyarrow: its info, tasks and episode rows, and each episode's frames.

    (Not LeRobot's own ``LeRobotDataset``: this reads the files without the ``lerobot`` package, for the import.)"""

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
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not math.isfinite(fps) \
                or not 0 < fps <= MAX_FPS:
            raise BridgeError(f"{info_path}: fps must be a number of frames per second in (0, {MAX_FPS}], got {fps!r}")
        if not isinstance(info["features"], dict):
            raise BridgeError(f"{info_path}: features must be an object, got {type(info['features']).__name__}")
        for key, ft in info["features"].items():
            if not isinstance(ft, dict) or "dtype" not in ft or "shape" not in ft:
                raise BridgeError(f"{info_path}: features[{key!r}] needs 'dtype' and 'shape', got {ft!r}")
            shape = ft["shape"]
            if not isinstance(shape, list) or not all(type(d) is int and d >= 1 for d in shape):
                raise BridgeError(
                    f"{info_path}: features[{key!r}] shape must be a list of positive integers, got {shape!r}"
                )
        self.info = info
        self.fps = float(fps)
        self.features: dict[str, dict] = info["features"]
        self.episodes = self._load_episodes()
        total = info.get("total_episodes")
        if total is not None and (type(total) is not int or total != len(self.episodes)):
            raise BridgeError(
                f"{info_path}: total_episodes is {total!r} but meta/episodes lists {len(self.episodes)} episodes"
            )
        self.tasks = self._load_tasks()
        self._data_cache: tuple[Path, Any] | None = None

    # -- metadata ---------------------------------------------------------------------------------------------
    def _load_episodes(self) -> list[dict]:
        pa, pq = pyarrow_modules()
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
        for r in rows:  # the global frame range [from, to) must hold the episode's length
            lo, hi, n = int(r["dataset_from_index"]), int(r["dataset_to_index"]), int(r["length"])
            if lo < 0 or hi - lo != n:
                raise BridgeError(
                    f"{folder}: episode {r['episode_index']}: dataset_from_index {lo} to dataset_to_index {hi} does "
                    f"not span its length {n}"
                )
        return rows

    def _load_tasks(self) -> dict[int, str]:
        _, pq = pyarrow_modules()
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
        _, pq = pyarrow_modules()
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
        # every feature info.json lists is a column, videos apart (a dropped one would be filled in silently)
        missing = [k for k, ft in self.features.items() if ft.get("dtype") != "video" and k not in table.column_names]
        if missing:
            raise BridgeError(f"{path}: no column for the feature(s) {', '.join(map(repr, missing))} that "
                              f"{self.info_path} lists")
        rows = table.filter(pc.equal(table.column("episode_index"), i))
        rows = rows.take(pc.sort_indices(rows.column("frame_index")))
        if rows.num_rows != int(ep["length"]):
            raise BridgeError(
                f"{path}: episode {i} has {rows.num_rows} rows, but meta/episodes says its length is {ep['length']}"
            )
        if rows.num_rows == 0:
            raise BridgeError(f"{path}: episode {i} has no frames")
        if "index" in rows.column_names:  # LeRobot's global frame index: what the episode table's range counts
            index = rows.column("index").to_numpy(zero_copy_only=False)
            lo = int(ep["dataset_from_index"])
            if not np.array_equal(index, np.arange(lo, lo + rows.num_rows)):
                raise BridgeError(
                    f"{path}: episode {i}'s frames have index {index[:3].tolist()}..., but meta/episodes says they "
                    f"are dataset_from_index {lo} to dataset_to_index {ep['dataset_to_index']}"
                )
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
        from ..video import read_frames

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
