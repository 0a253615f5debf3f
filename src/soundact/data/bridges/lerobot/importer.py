"""LeRobot v3.0 folder + per-episode WAV files -> a soundact episode store: :func:`import_lerobot`."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ....staging import recover
from ...checks import VALUE_LIMIT
from ...store import DatasetError, EpisodeStore
from .. import BridgeError, staged_folder
from ..wav import read_wav
from .reader import LeRobotFolder
from .v3_layout import (
    AUDIO_INDEX,
    AUDIO_PATTERN,
    CODEBASE_VERSION,
    DEFAULT_ACTION_KEY,
    DEFAULT_STATE_KEY,
    IMAGE_PREFIX,
    INFO_COLUMN,
)


@dataclass
class _Features:
    """The features an import reads, checked against info.json."""

    image_key: str
    state_key: str
    action_key: str
    dims: dict[str, int]  # "state", "action": values per frame
    hw: tuple[int, int]


@dataclass
class _Audio:
    """Where each episode's WAV is, and how its samples are lined up with the frames."""

    template: str
    files: list[Path]
    ours: dict | None  # info.json's "audio" entry of a soundact export
    use_index_column: bool  # the export's audio_index column, as it is
    time_column: str | None  # the export's own timestamps
    offset_s: float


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
    ds = LeRobotFolder(root)
    out = Path(out)
    features = _features(ds, image_key, state_key, action_key)
    audio = _audio(ds, audio_dir, audio_pattern, audio_offset)
    meta = _store_meta(ds, features, audio_template=audio.template, audio_offset=audio_offset)
    _check_out(out, overwrite)
    store = None
    # written beside ``out`` and swapped in once whole: a failure at any episode leaves an existing store as it was
    with staged_folder(out) as tmp:
        for i in range(len(ds.episodes)):
            rate, sound = read_wav(audio.files[i], f"episode {i}")
            if store is None:
                meta["audio_rate"] = rate
                store = EpisodeStore.create(tmp, meta, image_shape=features.hw, state_dim=features.dims["state"],
                                            action_dim=features.dims["action"], audio_channels=sound.shape[0])
            _check_wav(store, audio, i, rate, sound)
            arrays = _episode_arrays(ds, i, features, audio, rate, sound)
            try:
                store.append_episode(**arrays)
            except DatasetError as exc:  # said of the source episode, not of the staged store beside ``out``
                raise BridgeError(str(exc).replace(f"{tmp}: ", f"{ds.root}: ")) from None
        if store is None:
            raise BridgeError(f"{ds.root}: the dataset has no episodes")
        try:  # every rule of the format, before the new store replaces anything of the user's
            EpisodeStore.open(tmp).verify()
        except DatasetError as exc:
            raise BridgeError(f"{ds.root}: the imported data breaks a rule of the store's format, so nothing was "
                              f"written: {str(exc).replace(f'{tmp}: ', '')}") from None
    return EpisodeStore.open(out)


# LeRobot's bookkeeping columns (and the two a soundact export adds): never a state or an action
BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index", AUDIO_INDEX, "soundact.timestamp")


def _features(ds: LeRobotFolder, image_key: str | None, state_key: str, action_key: str) -> _Features:
    if image_key is None:
        cams = [k for k in ds.camera_keys() if k.startswith(IMAGE_PREFIX)] or ds.camera_keys()
        if not cams:
            raise BridgeError(f"{ds.info_path}: no image or video feature (features: {', '.join(ds.features)})")
        image_key = cams[0]
    ds.feature(image_key, "image", ("video", "image"))
    dims = {}
    for key, role in ((state_key, "state"), (action_key, "action")):
        if key in BOOKKEEPING:
            raise BridgeError(
                f"{ds.info_path}: {key!r} is one of LeRobot's bookkeeping columns ({', '.join(BOOKKEEPING)}), not "
                f"a {role}; name the {role} feature (--{role}-key)"
            )
        ft = ds.feature(key, role)
        if ft["dtype"] in ("video", "image", "string") or len(ft["shape"]) != 1:
            raise BridgeError(
                f"{ds.info_path}: feature {key!r} (the {role}) must be numeric with a 1-d shape, "
                f"got dtype {ft['dtype']!r} shape {list(ft['shape'])}"
            )
        dims[role] = int(ft["shape"][0])
    return _Features(image_key, state_key, action_key, dims, ds.image_hw(image_key))


def _export_audio_entry(ds: LeRobotFolder) -> dict | None:
    """info.json's ``audio`` entry, as a soundact export writes it, checked field by field (None if absent)."""
    ours = ds.info.get("audio")
    if ours is None:
        return None
    where = f"{ds.info_path}: audio"
    if not isinstance(ours, dict):
        raise BridgeError(f"{where} must be an object, got {type(ours).__name__}")
    path = ours.get("path")
    if path is not None and (not isinstance(path, str) or Path(path).is_absolute() or ".." in Path(path).parts):
        raise BridgeError(f"{where}.path must be a file pattern inside the dataset folder, got {path!r}")
    for key in ("index_column", "time_column"):
        if ours.get(key) is not None and (not isinstance(ours[key], str) or ours[key] not in ds.features):
            raise BridgeError(f"{where}.{key} must name one of the features, got {ours[key]!r}")
    for key, allowed in (("sample_format", ("float32", "int16")), ("format", ("wav",))):
        if ours.get(key) is not None and ours[key] not in allowed:
            raise BridgeError(f"{where}.{key} must be one of {list(allowed)}, got {ours[key]!r}")
    rate = ours.get("sample_rate")
    if rate is not None and (type(rate) is not int or not 1000 <= rate <= 768000):
        raise BridgeError(f"{where}.sample_rate must be a whole number of Hz in 1000..768000, got {rate!r}")
    channels = ours.get("channels")
    if channels is not None and (type(channels) is not int or channels < 1):
        raise BridgeError(f"{where}.channels must be a positive integer, got {channels!r}")
    return ours


def _audio(ds: LeRobotFolder, audio_dir: str | Path | None, audio_pattern: str | None,
           audio_offset: float | None) -> _Audio:
    ours = _export_audio_entry(ds)
    if audio_dir is None:
        if ours is None or "path" not in ours:
            raise BridgeError(
                f"{ds.root}: LeRobot datasets carry no audio; give the folder of per-episode WAV files (audio_dir, "
                f"--audio-dir) and their name pattern (default {AUDIO_PATTERN!r})"
            )
        template = str(ds.root / ours["path"])
    else:
        template = str(Path(audio_dir) / (audio_pattern or AUDIO_PATTERN))
    files = []
    for i in range(len(ds.episodes)):
        try:
            files.append(Path(template.format(episode_index=i, index=i)))
        except (KeyError, IndexError, ValueError) as exc:
            source = f"{ds.info_path}: audio.path" if audio_dir is None else "audio pattern (--audio-pattern)"
            raise BridgeError(
                f"{source} {template!r} cannot be filled in ({type(exc).__name__}: {exc}); "
                "use {episode_index}, e.g. episode_{episode_index:06d}.wav"
            ) from None
    missing = [(i, p) for i, p in enumerate(files) if not p.is_file()]
    if missing:
        shown = "; ".join(f"episode {i}: {p}" for i, p in missing[:5]) + (" ..." if len(missing) > 5 else "")
        raise BridgeError(f"{len(missing)} of {len(files)} episodes have no audio file ({shown})")
    if audio_offset is not None and not math.isfinite(audio_offset):
        raise BridgeError(f"audio_offset must be a finite number of seconds, got {audio_offset!r}")
    return _Audio(
        template=template, files=files, ours=ours,
        use_index_column=ours is not None and ours.get("index_column") == AUDIO_INDEX and audio_offset is None,
        time_column=ours.get("time_column") if ours is not None else None,
        offset_s=0.0 if audio_offset is None else float(audio_offset),
    )


def _store_meta(ds: LeRobotFolder, f: _Features, *, audio_template: str, audio_offset: float | None) -> dict:
    """The store's meta: a soundact export's own, else LeRobot's fps, names and where it came from."""
    meta = dict(ds.info.get("soundact_meta") or {}) if isinstance(ds.info.get("soundact_meta"), dict) else {}
    for k in ("image_size", "audio_channels"):  # the store derives these from the arrays
        meta.pop(k, None)
    meta.update(control_rate=ds.fps, source=meta.get("source", "lerobot"))
    for key, role in ((f.state_key, "state_names"), (f.action_key, "action_names")):
        dim = f.dims[role.split("_")[0]]
        names = _names(ds.features[key].get("names"), dim)
        if names is not None:
            meta[role] = names
        elif role in meta and len(meta[role]) != dim:
            meta.pop(role)
    meta["imported_from"] = {
        "format": "lerobot", "codebase_version": CODEBASE_VERSION, "root": str(ds.root),
        "robot_type": ds.info.get("robot_type"), "image_key": f.image_key, "state_key": f.state_key,
        "action_key": f.action_key, "audio": audio_template, "audio_offset_s": audio_offset,
    }
    return meta


def _check_out(out: Path, overwrite: bool) -> None:
    recover(out)  # a replacement killed half-way put back first, so the checks below see what the user has
    if out.exists() and not overwrite:
        raise BridgeError(f"{out}: already exists (pass overwrite=True / --overwrite to replace it)")
    if out.exists() and not (out / "zarr.json").is_file():
        raise BridgeError(f"{out}: exists and is not a soundact store (no zarr.json); refusing to replace it")


def _check_wav(store: EpisodeStore, audio: _Audio, i: int, rate: int, sound: np.ndarray) -> None:
    where, path = f"episode {i}", audio.files[i]
    if audio.use_index_column and audio.ours is not None and audio.ours.get("sample_rate") not in (None, rate):
        raise BridgeError(
            f"{where}: audio file {path} is at {rate} Hz, the exported audio_index counts samples at "
            f"{audio.ours.get('sample_rate')} Hz; give --audio-offset to compute the indices for these files"
        )
    if rate != store.audio_rate:
        raise BridgeError(f"{where}: audio file {path} is at {rate} Hz, the earlier ones at {store.audio_rate} Hz")
    if sound.shape[0] != store.audio_channels:
        raise BridgeError(
            f"{where}: audio file {path} has {sound.shape[0]} channels, the earlier ones {store.audio_channels}"
        )
    said = audio.ours.get("channels") if audio.ours is not None else None
    if said is not None and sound.shape[0] != said:
        raise BridgeError(f"{where}: audio file {path} has {sound.shape[0]} channels, info.json's audio.channels "
                          f"says {said}")


def _episode_arrays(ds: LeRobotFolder, i: int, f: _Features, audio: _Audio, rate: int,
                    sound: np.ndarray) -> dict[str, Any]:
    """Episode ``i`` as :meth:`EpisodeStore.append_episode` takes it."""
    path, rows = ds.episode_rows(i)
    grid = rows.column("frame_index").to_numpy().astype(np.float64) / ds.fps
    ts = ds.column(path, rows, "timestamp", 1)[:, 0].astype(np.float64) if "timestamp" in rows.column_names else grid
    # LeRobot's timestamps are float32 k / fps: take the exact grid value where they are on it, so that the
    # audio index below does not shift by a sample through float32 rounding
    ts = np.where(np.abs(ts - grid) < 1e-4, grid, ts)
    _check_increasing(path, i, "timestamp", ts)
    images = ds.images(i, f.image_key, path, rows, ts)
    if audio.time_column and audio.time_column in rows.column_names:
        ts = ds.column(path, rows, audio.time_column, 1)[:, 0].astype(np.float64)  # the store's own timestamps
        _check_increasing(path, i, audio.time_column, ts)
    h, w = f.hw
    if images.shape[1:3] != (h, w):
        raise BridgeError(
            f"episode {i}: feature {f.image_key!r} frames are {images.shape[1]}x{images.shape[2]} (HxW), "
            f"info.json's shape says {h}x{w}"
        )
    if audio.use_index_column:  # (info.json lists the column, so the frame table has it: the reader checks)
        audio_index = ds.column(path, rows, AUDIO_INDEX, 1)[:, 0].astype(np.int64)
        if audio_index.size and not 0 <= audio_index.min() <= audio_index.max() <= sound.shape[1]:
            k = int(np.argmax((audio_index < 0) | (audio_index > sound.shape[1])))
            raise BridgeError(
                f"episode {i}: audio file {audio.files[i]} has {sound.shape[1]} samples, but the frame table's "
                f"{AUDIO_INDEX} at frame {k} is {int(audio_index[k])} (the file is truncated, or not this episode's)"
            )
    else:
        # the first sample at or after each frame's time (what step t has heard ends there)
        audio_index = np.clip(np.ceil((ts - audio.offset_s) * rate - 1e-6), 0, sound.shape[1]).astype(np.int64)
    ep = ds.episodes[i]
    info = _episode_info(ep)
    info.update(lerobot_episode_index=i, tasks=list(ep.get("tasks") or []))
    values = {}
    for role, key in (("state", f.state_key), ("action", f.action_key)):
        values[role] = ds.column(path, rows, key, f.dims[role]).astype(np.float32)
        bad = np.argwhere(~np.isfinite(values[role]) | (np.abs(values[role]) > VALUE_LIMIT))
        if bad.size:
            k, d = (int(x) for x in bad[0])
            raise BridgeError(f"{path}: column {key!r} (the {role}) of episode {i} has the value "
                              f"{float(values[role][k, d]):.6g} at frame {k}, entry {d}: not finite, or beyond the store's "
                              f"limit of +-{VALUE_LIMIT:g}")
    return {"image": images, **values, "timestamp": ts, "audio": sound, "audio_index": audio_index, "info": info}


def _check_increasing(path: Path, i: int, column: str, ts: np.ndarray) -> None:
    ok = np.isfinite(ts)
    steps = np.diff(ts) > 0
    if not ok.all() or not steps.all():
        k = int(np.flatnonzero(~ok)[0]) if not ok.all() else int(np.flatnonzero(~steps)[0]) + 1
        before = f"{ts[k - 1]:.4f} s at frame {k - 1} to " if k else ""
        raise BridgeError(f"{path}: column {column!r} of episode {i} must be finite and increase frame by frame; it "
                          f"goes from {before}{ts[k]} at frame {k}")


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
