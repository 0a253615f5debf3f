"""Bring real recordings to the episode format: timestamped streams at native rates -> one 20 Hz episode.

Inputs are what a rig logs: video frames (60 Hz in the paper), audio blocks (48 kHz) each stamped with the
host time of its first sample, end-effector poses (100 Hz) and the gripper state (30 Hz), all stamped by one
host clock. Every stream reaches the host late by its own latency (ManiWAV measured 0.17 s for the camera and
0.23 s for the microphones), so a stream's event time is ``timestamp - latency``; the latencies are
parameters of :class:`SyncConfig`.

On the common span of all streams a grid ``t_k = t_0 + k / control_rate`` is laid down. Step k gets

- the image: the latest frame at or before ``t_k`` (``image_mode="previous"``, causal: what the robot
  could have seen) or the nearest frame (``"nearest"``);
- the pose: interpolated at ``t_k`` (linear for the position, slerp for an orientation quaternion);
- the gripper: the last value at or before ``t_k`` (held);
- the audio: kept as one continuous stream (never cut into per-step blocks), resampled as a whole with
  ``torchaudio.functional.resample`` when ``audio_rate`` is set; ``audio_index[k]`` is the index of the
  first sample at or after ``t_k``, so step k's audio window ends just before ``t_k``;
- the action: the relative pose change from ``t_k`` to ``t_{k+1}`` (the last grid point only serves the
  last action, so an episode has one step fewer than its grid).

Dropped video frames, pose or gripper samples are tolerated up to a gap of ``max_gap`` seconds; a longer
gap is an error that names the stream and the time. Audio blocks carry jittered timestamps; the sample clock
is trusted between them and a jump in the block timestamps beyond ``audio_jitter`` is a dropout, filled
with silence up to ``audio_max_gap`` and an error beyond.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from .store import DatasetError, Episode, EpisodeStore

#: ManiWAV's measured latencies (seconds), a starting point for a similar rig; measure your own.
MANIWAV_LATENCY = {"video": 0.17, "audio": 0.23, "pose": 0.0, "gripper": 0.0}

# Sample-index rounding tolerance: times that land within this many samples of a sample instant count as on it.
_EPS_SAMPLES = 1e-6


class SyncError(DatasetError):
    """Streams that cannot be synchronised; the message names the stream, the time and the tolerance."""


@dataclass
class Stream:
    """A timestamped stream: ``values[i]`` was logged at host time ``timestamps[i]`` (seconds)."""

    timestamps: np.ndarray
    values: np.ndarray


@dataclass
class AudioBlocks:
    """Audio as the device delivers it: ``blocks[b]`` is float [C, n_b]; ``timestamps[b]`` the host time of its
    first sample; ``rate`` the device sample rate (Hz). ``blocks`` may also be one array [B, C, n]."""

    timestamps: np.ndarray
    blocks: Sequence[np.ndarray] | np.ndarray
    rate: int


@dataclass
class SyncConfig:
    control_rate: float = 20.0
    #: seconds each stream's timestamps lag the event they record (keys: video, audio, pose, gripper)
    latency: dict[str, float] = field(default_factory=lambda: {"video": 0.0, "audio": 0.0, "pose": 0.0, "gripper": 0.0})
    image_mode: Literal["previous", "nearest"] = "previous"
    #: longest tolerated interval between consecutive samples, seconds (dropped frames make gaps)
    max_gap: dict[str, float] = field(default_factory=lambda: {"video": 0.1, "pose": 0.05, "gripper": 0.2})
    #: audio block timestamps may wander this much (s) before a jump counts as dropped audio; None: half a block
    audio_jitter: float | None = None
    #: longest audio dropout filled with silence, seconds
    audio_max_gap: float = 0.05
    #: resample the stored audio to this rate (Hz); None keeps the device rate
    audio_rate: int | None = None
    #: seconds of audio before the first step kept in the episode (its windows are zero padded before that)
    audio_pre_roll: float = 0.0
    #: resize frames to (H, W); None keeps them as recorded
    image_size: tuple[int, int] | None = None
    #: append the next gripper value to each action
    gripper_in_action: bool = False

    def __post_init__(self) -> None:
        """Every number within a range that makes physical sense (a rate of 0 divides by zero, a NaN latency
        shifts every stream by NaN), checked when the config is made, before any recording is touched."""
        def number(name: str, value, lo: float, hi: float, *, open_lo: bool = False) -> None:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) \
                and (lo < value if open_lo else lo <= value) and value <= hi
            if not ok:
                raise SyncError(f"SyncConfig.{name} must be a finite number in {'(' if open_lo else '['}{lo:g}, "
                                f"{hi:g}], got {value!r}")

        number("control_rate", self.control_rate, 0, 1000, open_lo=True)
        for key, value in dict(self.latency).items():
            number(f"latency[{key!r}]", value, -5, 5)
        for key, value in dict(self.max_gap).items():
            number(f"max_gap[{key!r}]", value, 0, 60, open_lo=True)
        if self.audio_jitter is not None:
            number("audio_jitter", self.audio_jitter, 0, 10)
        number("audio_max_gap", self.audio_max_gap, 0, 10)
        if self.audio_rate is not None:
            number("audio_rate", self.audio_rate, 1000, 768000)
        number("audio_pre_roll", self.audio_pre_roll, 0, 60)
        if self.image_size is not None:
            size = tuple(self.image_size)
            if len(size) != 2 or not all(type(v) is int and 1 <= v <= 4096 for v in size):
                raise SyncError(f"SyncConfig.image_size must be (height, width), each a whole number of pixels in "
                                f"[1, 4096], got {self.image_size!r}")


@dataclass
class SyncedEpisode:
    image: np.ndarray  # uint8 [T, H, W, 3]
    state: np.ndarray  # float32 [T, P + 1]: pose then gripper
    action: np.ndarray  # float32 [T, A]
    timestamp: np.ndarray  # float64 [T], seconds since t_0
    audio: np.ndarray  # float32 [C, n] at audio_rate
    audio_index: np.ndarray  # int64 [T], local
    audio_rate: int
    t0: float  # host time of step 0 (latency corrected)
    info: dict = field(default_factory=dict)

    def arrays(self) -> dict[str, Any]:
        """Keyword arguments for :meth:`EpisodeStore.append_episode` (the same fields as a stored Episode)."""
        return Episode.arrays(self)  # type: ignore[arg-type]

    def append_to(self, store: EpisodeStore) -> int:
        if store.audio_rate != self.audio_rate:
            raise SyncError(
                f"{store.path}: the dataset's audio is at {store.audio_rate} Hz, this episode's at {self.audio_rate} Hz "
                "(set SyncConfig.audio_rate to the dataset's rate)"
            )
        if abs(store.control_rate - self.info.get("control_rate", store.control_rate)) > 1e-9:
            raise SyncError(
                f"{store.path}: the dataset runs at {store.control_rate} Hz, this episode at {self.info['control_rate']} Hz"
            )
        return store.append_episode(**self.arrays())


# ---------------------------------------------------------------------------------------------------
def _times(ts: Any, name: str) -> np.ndarray:
    t = np.asarray(ts, dtype=np.float64)
    if t.ndim != 1 or t.size == 0:
        raise SyncError(f"{name}: timestamps must be a non-empty 1-D array, got shape {list(t.shape)}")
    if not np.all(np.isfinite(t)):
        raise SyncError(f"{name}: timestamp {int(np.argmax(~np.isfinite(t)))} is not finite")
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.argmax(d <= 0))
        raise SyncError(f"{name}: timestamps must increase; sample {i + 1} ({t[i + 1]:.6f} s) follows {t[i]:.6f} s")
    return t


def _check_gaps(name: str, t: np.ndarray, lo: float, hi: float, max_gap: float) -> int:
    """Error on a gap longer than ``max_gap`` inside [lo, hi]; returns the estimated number of dropped samples."""
    if t.size < 2:
        return 0
    d = np.diff(t)
    # only intervals that overlap the episode's span matter
    inside = (t[1:] >= lo) & (t[:-1] <= hi)
    bad = np.nonzero(inside & (d > max_gap))[0]
    if bad.size:
        i = int(bad[0])
        raise SyncError(
            f"{name}: no sample for {d[i]:.3f} s between {t[i] - lo:.3f} s and {t[i + 1] - lo:.3f} s after the episode "
            f"start (longest tolerated gap {max_gap:.3f} s; dropped frames?)"
        )
    period = float(np.median(d))
    return int(np.sum(np.maximum(np.round(d[inside] / period) - 1, 0)))


def _concat_audio(audio: AudioBlocks, latency: float, jitter: float | None, max_gap: float):
    """The continuous stream [C, M] and the (corrected) time of its sample 0; dropouts become silence."""
    rate = audio.rate
    if isinstance(rate, bool) or not isinstance(rate, (int, np.integer)) or rate <= 0:
        raise SyncError(f"audio: rate must be a positive int (Hz), got {rate!r}")
    blocks = [np.asarray(b, dtype=np.float32) for b in audio.blocks]
    ts = _times(audio.timestamps, "audio") - latency
    if len(blocks) != ts.size:
        raise SyncError(f"audio: {len(blocks)} blocks but {ts.size} timestamps")
    chans = {b.shape[0] if b.ndim == 2 else None for b in blocks}
    if len(chans) != 1 or None in chans:
        raise SyncError(f"audio: every block must be [C, n] with the same C, got shapes {sorted({b.shape for b in blocks})}")
    for i, b in enumerate(blocks):
        if b.shape[1] == 0:
            raise SyncError(f"audio: block {i} is empty")
        if not np.all(np.isfinite(b)):
            raise SyncError(f"audio: block {i} has non-finite samples")
    sizes = np.array([b.shape[1] for b in blocks])
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    # Each block's implied start-of-stream time; constant but for jitter, stepping up at a dropout.
    d = ts - offsets / rate
    thr = jitter if jitter is not None else 0.5 * float(np.median(sizes)) / rate
    jumps = np.diff(d)
    back = np.nonzero(jumps < -thr)[0]
    if back.size:
        i = int(back[0]) + 1
        raise SyncError(
            f"audio: block {i} is stamped {-jumps[i - 1]:.4f} s earlier than the samples before it allow "
            f"(overlapping blocks or a clock step; jitter tolerance {thr:.4f} s)"
        )
    cuts = np.nonzero(jumps > thr)[0] + 1
    segments = np.split(np.arange(len(blocks)), cuts)
    seg_start = [float(np.median(d[s])) for s in segments]  # robust to jitter
    a0 = seg_start[0]
    pieces: list[np.ndarray] = []
    gaps: list[dict] = []
    pos = 0
    for k, seg in enumerate(segments):
        if k:
            # where this segment's first sample belongs on the continuous sample grid
            want = int(round((seg_start[k] - a0) * rate + offsets[seg[0]]))
            missing = want - pos
            if missing / rate > max_gap:
                raise SyncError(
                    f"audio: {missing / rate:.3f} s of audio missing before block {int(seg[0])} "
                    f"(at {pos / rate:.3f} s into the stream; at most {max_gap:.3f} s is filled with silence)"
                )
            if missing > 0:
                pieces.append(np.zeros((blocks[0].shape[0], missing), np.float32))
                gaps.append({"at_sample": pos, "samples": missing})
                pos += missing
        for b in seg:
            pieces.append(blocks[b])
            pos += blocks[b].shape[1]
    return np.concatenate(pieces, axis=1), a0, gaps


def _first_at_or_after(times: np.ndarray, start: float, rate: float) -> np.ndarray:
    """Index of the first sample (sample i at ``start + i / rate``) whose time is >= each of ``times``."""
    return np.ceil((times - start) * rate - _EPS_SAMPLES).astype(np.int64)


def _resize_frames(frames: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import torch
    import torch.nn.functional as F

    x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float()
    y = F.interpolate(x, size=tuple(size), mode="bilinear", antialias=True, align_corners=False)
    return y.round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).numpy()


def synchronize(
    *,
    video: Stream,
    audio: AudioBlocks,
    pose: Stream,
    gripper: Stream,
    config: SyncConfig | None = None,
) -> SyncedEpisode:
    """Synchronise one recording to the control rate (see the module docstring for the rules).

    ``video.values`` uint8 [N, H, W, 3]; ``pose.values`` float [N, 3] (position, m) or [N, 7] (position and a
    unit quaternion x, y, z, w); ``gripper.values`` float [N] or [N, 1]. State is pose then gripper; the action
    is the position change (and, with a quaternion, the rotation change as a rotation vector, world frame)
    from step k to k + 1, plus the next gripper value if ``gripper_in_action``.
    """
    cfg = config or SyncConfig()
    unknown = set(cfg.latency) - {"video", "audio", "pose", "gripper"}
    if unknown:
        raise SyncError(f"SyncConfig.latency: unknown stream(s) {sorted(unknown)} (video, audio, pose, gripper)")
    lat = {k: float(cfg.latency.get(k, 0.0)) for k in ("video", "audio", "pose", "gripper")}
    gaps = {"video": 0.1, "pose": 0.05, "gripper": 0.2, **cfg.max_gap}
    rate = float(cfg.control_rate)
    if not rate > 0:
        raise SyncError(f"SyncConfig.control_rate must be positive, got {cfg.control_rate!r}")
    (tv, frames), (tp, pv), (tg, gv) = _checked_streams(video, pose, gripper, lat)
    stream, a0, audio_gaps = _concat_audio(audio, lat["audio"], cfg.audio_jitter, cfg.audio_max_gap)
    arate = int(audio.rate)
    grid = _common_grid(tv, tp, tg, a0, a0 + (stream.shape[1] - 1) / arate, rate)
    t0, hi = grid[0], grid[-1]
    dropped = {name: _check_gaps(name, t, t0, hi, gaps[name]) for name, t in (("video", tv), ("pose", tp),
                                                                               ("gripper", tg))}
    steps = grid[:-1]
    image = _images_at(frames, tv, steps, cfg)
    pose_g, action = _pose_and_action(tp, pv, grid)
    tol = 1e-9  # a sample stamped exactly at t_k counts as at or before it despite rounding
    grip = gv[np.searchsorted(tg, grid + tol, side="right") - 1, 0]  # held
    state = np.concatenate([pose_g[:-1], grip[:-1, None]], axis=1)
    if cfg.gripper_in_action:
        action = np.concatenate([action, grip[1:, None]], axis=1)
    audio_ep, audio_index, out_rate = _audio_span(stream, arate, a0, grid, cfg)
    info = {"source": "real", "control_rate": rate, "t0": float(t0), "latency": lat, "image_mode": cfg.image_mode,
            "dropped": dropped, "audio_gaps": audio_gaps, "audio_device_rate": arate}
    return SyncedEpisode(
        image=np.ascontiguousarray(image),
        state=state.astype(np.float32),
        action=action.astype(np.float32),
        timestamp=steps - t0,
        audio=audio_ep,
        audio_index=audio_index,
        audio_rate=out_rate,
        t0=float(t0),
        info=info,
    )


def _checked_streams(video: Stream, pose: Stream, gripper: Stream, lat: dict[str, float]):
    """((event times, frames), (times, poses), (times, gripper [N, 1])), each checked for shape and values."""
    tv = _times(video.timestamps, "video") - lat["video"]
    tp = _times(pose.timestamps, "pose") - lat["pose"]
    tg = _times(gripper.timestamps, "gripper") - lat["gripper"]
    frames = np.asarray(video.values)
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[3] != 3:
        raise SyncError(f"video: frames must be uint8 [N, H, W, 3], got {frames.dtype} {list(frames.shape)}")
    if frames.shape[0] != tv.size:
        raise SyncError(f"video: {frames.shape[0]} frames but {tv.size} timestamps")
    pv = np.asarray(pose.values, dtype=np.float64)
    if pv.ndim != 2 or pv.shape[1] not in (3, 7) or pv.shape[0] != tp.size:
        raise SyncError(f"pose: values must be [N, 3] or [N, 7] with N = {tp.size} timestamps, got {list(pv.shape)}")
    gv = np.asarray(gripper.values, dtype=np.float64).reshape(len(gripper.values), -1)
    if gv.shape != (tg.size, 1):
        raise SyncError(f"gripper: values must be [N] or [N, 1] with N = {tg.size} timestamps, got {list(gv.shape)}")
    for name, v in (("pose", pv), ("gripper", gv)):
        if not np.all(np.isfinite(v)):
            raise SyncError(f"{name}: sample {int(np.argwhere(~np.isfinite(v))[0, 0])} is not finite")
    return (tv, frames), (tp, pv), (tg, gv)


def _common_grid(tv: np.ndarray, tp: np.ndarray, tg: np.ndarray, a0: float, a_last: float, rate: float) -> np.ndarray:
    """The control grid on the common span: every stream has a sample at or before its first point and at or
    after its last."""
    t0 = max(tv[0], tp[0], tg[0], a0)
    t_end = min(tv[-1], tp[-1], tg[-1], a_last)
    n_grid = int(math.floor((t_end - t0) * rate + 1e-9)) + 1 if t_end >= t0 else 0
    if n_grid < 2:
        raise SyncError(
            f"the streams overlap for {max(t_end - t0, 0):.3f} s, less than one control step ({1 / rate:.3f} s): "
            f"after latency correction video covers [{tv[0]:.3f}, {tv[-1]:.3f}], audio [{a0:.3f}, {a_last:.3f}], "
            f"pose [{tp[0]:.3f}, {tp[-1]:.3f}], gripper [{tg[0]:.3f}, {tg[-1]:.3f}] s"
        )
    return t0 + np.arange(n_grid) / rate


def _images_at(frames: np.ndarray, tv: np.ndarray, steps: np.ndarray, cfg: SyncConfig) -> np.ndarray:
    tol = 1e-9  # a frame stamped exactly at t_k counts as at or before it despite rounding
    prev = np.searchsorted(tv, steps + tol, side="right") - 1
    if cfg.image_mode == "previous":
        idx = prev
    elif cfg.image_mode == "nearest":
        nxt = np.minimum(prev + 1, tv.size - 1)
        idx = np.where(np.abs(tv[nxt] - steps) < np.abs(steps - tv[prev]), nxt, prev)
    else:
        raise SyncError(f"SyncConfig.image_mode must be 'previous' or 'nearest', got {cfg.image_mode!r}")
    image = frames[idx]
    if cfg.image_size is not None and tuple(cfg.image_size) != tuple(image.shape[1:3]):
        image = _resize_frames(image, cfg.image_size)
    return image


def _pose_and_action(tp: np.ndarray, pv: np.ndarray, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pose at every grid point (position linear, orientation by slerp) and the change to the next one."""
    pos = np.stack([np.interp(grid, tp, pv[:, j]) for j in range(3)], axis=1)
    if pv.shape[1] != 7:
        return pos, pos[1:] - pos[:-1]
    from scipy.spatial.transform import Rotation, Slerp

    norms = np.linalg.norm(pv[:, 3:], axis=1)
    if np.any(np.abs(norms - 1) > 1e-3):
        raise SyncError(f"pose: quaternion {int(np.argmax(np.abs(norms - 1) > 1e-3))} is not unit length")
    rots = Slerp(tp, Rotation.from_quat(pv[:, 3:]))(np.clip(grid, tp[0], tp[-1]))
    quat = rots.as_quat()
    # keep the sign continuous so the state does not flip between q and -q
    for k in range(1, len(quat)):
        if np.dot(quat[k], quat[k - 1]) < 0:
            quat[k] = -quat[k]
    drot = (rots[1:] * rots[:-1].inv()).as_rotvec()
    return np.concatenate([pos, quat], axis=1), np.concatenate([pos[1:] - pos[:-1], drot], axis=1)


def _audio_span(stream: np.ndarray, arate: int, a0: float, grid: np.ndarray,
                cfg: SyncConfig) -> tuple[np.ndarray, np.ndarray, int]:
    """(the episode's audio, audio_index, its rate): the whole stream resampled once, then the episode's span
    (from the pre-roll before the first step to the last grid point) taken on the new grid."""
    out_rate = int(cfg.audio_rate) if cfg.audio_rate is not None else arate
    if out_rate <= 0:
        raise SyncError(f"SyncConfig.audio_rate must be a positive int, got {cfg.audio_rate!r}")
    if out_rate != arate:
        import torch
        import torchaudio.functional as AF

        stream = AF.resample(torch.from_numpy(stream), arate, out_rate).numpy()
    t0 = grid[0]
    first = max(0, int(_first_at_or_after(np.array([t0 - max(cfg.audio_pre_roll, 0.0)]), a0, out_rate)[0]))
    ends = _first_at_or_after(grid, a0, out_rate)
    last = min(int(ends[-1]), stream.shape[1])  # audio up to the last grid point: the whole of the last step
    audio_ep = np.ascontiguousarray(stream[:, first:last], dtype=np.float32)
    audio_index = np.clip(ends[:-1] - first, 0, audio_ep.shape[1]).astype(np.int64)
    return audio_ep, audio_index, out_rate
