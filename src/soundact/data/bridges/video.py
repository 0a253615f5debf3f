"""MP4 video through PyAV: one file holds many episodes back to back, frame k of the file at time k / fps.

That is how LeRobot v3 stores a camera: an episode's frames are the ones between its ``from_timestamp`` and
``to_timestamp`` in the file, and frame t of the episode is the one at ``from_timestamp + timestamp[t]``.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

from . import BridgeError


def require_av():
    try:
        import av
    except ImportError:
        raise BridgeError(
            "reading or writing mp4 video needs PyAV: pip install av (or 'soundact[bridges]'); "
            "export-lerobot --images writes PNG frames instead"
        ) from None
    return av


def fps_fraction(fps: float) -> Fraction:
    return Fraction(fps).limit_denominator(1001)


class VideoWriter:
    """Appends RGB frames to one mp4 file; :attr:`frames` counts them (the next frame's index in the file)."""

    def __init__(self, path: Path, fps: float, width: int, height: int, *, codec: str = "libx264",
                 pix_fmt: str = "yuv420p", crf: int | None = 18, gop: int = 2):
        av = require_av()
        if pix_fmt == "yuv420p" and (width % 2 or height % 2):
            raise BridgeError(
                f"{path}: {codec} with pix_fmt yuv420p needs an even image size, the images are {height}x{width} "
                "(HxW); use pix_fmt yuv444p or PNG frames (--images)"
            )
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.rate = fps_fraction(fps)
        try:
            self._container = av.open(str(path), mode="w")
            stream = self._container.add_stream(codec, rate=self.rate)
        except Exception as exc:  # noqa: BLE001 - an unknown or missing encoder
            raise BridgeError(f"{path}: cannot open the {codec!r} video encoder: {exc}") from None
        try:
            stream.width, stream.height, stream.pix_fmt = width, height, pix_fmt
        except Exception as exc:  # noqa: BLE001 - PyAV's ValueError for a pixel format it does not know
            self._container.close()
            raise BridgeError(f"{path}: pix_fmt {pix_fmt!r} cannot be used with {codec!r}: {exc}") from None
        # a key frame every `gop` frames: LeRobot's readers seek to one and decode forward from it
        options = {"g": str(gop)}
        if crf is not None:
            options["crf"] = str(crf)
        stream.options = options
        stream.codec_context.time_base = 1 / self.rate
        self._stream = stream
        self.frames = 0
        # what info.json records: the codec ("h264"), not the encoder ("libx264"), as LeRobot's probe does
        self.codec_name = getattr(stream.codec_context.codec, "canonical_name", codec)
        self.pix_fmt = pix_fmt

    def write(self, images: np.ndarray) -> None:
        av = require_av()
        for img in images:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            frame.pts = self.frames
            frame.time_base = 1 / self.rate
            for packet in self._stream.encode(frame):
                self._container.mux(packet)
            self.frames += 1

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()

    def size_bytes(self) -> int:
        return self.path.stat().st_size if self.path.exists() else 0


def read_frames(path: Path, times: np.ndarray, fps: float, where: str) -> np.ndarray:
    """The frames of ``path`` at ``times`` (seconds in the file), uint8 [T, H, W, 3].

    Each time gets the decoded frame nearest to it, which must lie within 0.4 frame periods (so a missing frame is an
    error, not a silently repeated neighbour).
    """
    av = require_av()
    if not path.is_file():
        raise BridgeError(f"{where}: video file {path} does not exist")
    times = np.asarray(times, dtype=np.float64)
    tol = 0.4 / float(fps)
    lo, hi = float(times.min()) - tol, float(times.max()) + tol
    got_t: list[float] = []
    got_f: list[np.ndarray] = []
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            if lo > 0 and stream.time_base is not None:
                container.seek(int(lo / stream.time_base), stream=stream, backward=True, any_frame=False)
            for frame in container.decode(stream):
                if frame.time is None:
                    continue
                t = float(frame.time)
                if t < lo:
                    continue
                if t > hi:
                    break
                got_t.append(t)
                got_f.append(frame.to_ndarray(format="rgb24"))
    except BridgeError:
        raise
    except Exception as exc:  # noqa: BLE001 - av.error.* of every kind: a truncated or foreign file
        raise BridgeError(f"{where}: video file {path} cannot be decoded: {type(exc).__name__}: {exc}") from None
    if not got_t:
        raise BridgeError(f"{where}: video file {path} has no frames between {lo:.3f} s and {hi:.3f} s")
    have = np.asarray(got_t)
    order = np.argsort(have)
    have = have[order]
    pos = np.clip(np.searchsorted(have, times), 1, len(have) - 1) if len(have) > 1 else np.zeros(len(times), int)
    if len(have) > 1:
        left = have[pos - 1]
        pos = np.where(np.abs(times - left) <= np.abs(have[pos] - times), pos - 1, pos)
    gap = np.abs(have[pos] - times)
    if np.any(gap > tol):
        k = int(np.argmax(gap > tol))
        raise BridgeError(
            f"{where}: video file {path} has no frame at {times[k]:.4f} s (nearest at {have[pos[k]]:.4f} s; "
            f"frames are {1 / fps:.4f} s apart): the video is shorter than the episode or missing frames"
        )
    return np.stack([got_f[order[i]] for i in pos])
