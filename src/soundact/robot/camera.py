"""Camera sources: frames ``(host time of arrival, uint8 [H, W, 3] RGB)`` for the loop to pick from.

:class:`OpenCVCamera` (``cv2.VideoCapture``: any UVC camera, or a video file) and :class:`RealSenseCamera`
(the paper's wrist Intel RealSense D405 through ``pyrealsense2``) grab in a thread of their own; the loop drains
what arrived with :meth:`poll`. A driver error is raised by the next ``poll``; a camera that just stops delivering
is caught by the loop's timeout (:class:`~.errors.CameraTimeoutError`, and the arm is stopped). Both libraries
are imported when a camera is opened. :class:`FakeCamera` is fed by the caller (the simulator rig, tests).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from .errors import CameraError, RigError
from .streams import FedSource, StampedSource

log = logging.getLogger(__name__)


class Camera(StampedSource, Protocol):
    """What the loop reads: RGB frames stamped with their host time of arrival."""

    name: str
    timeout_s: float


class _ThreadedCamera:
    """Grabs frames in a thread; ``_open`` / ``_grab`` / ``_release`` are the driver's."""

    def __init__(self, name: str, timeout_s: float, clock: Callable[[], float] = time.monotonic):
        self.name, self.timeout_s, self.clock = name, float(timeout_s), clock
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # the driver's part, defined by each subclass
    def _open(self) -> None:
        raise NotImplementedError

    def _grab(self) -> np.ndarray | None:
        raise NotImplementedError

    def _release(self) -> None:
        raise NotImplementedError

    def start(self) -> None:
        self._open()
        self._thread = threading.Thread(target=self._run, name=f"camera {self.name}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                frame = self._grab()
                if frame is not None:
                    self._q.put((self.clock(), frame))
        except BaseException as exc:  # noqa: BLE001 - handed to the loop's thread
            self._error = exc

    def poll(self) -> list[tuple[float, np.ndarray]]:
        out = []
        while True:
            try:
                out.append(self._q.get_nowait())
            except queue.Empty:
                break
        if self._error is not None and not out:
            raise CameraError(f"camera {self.name!r}: the driver failed: {self._error}") from self._error
        return out

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._release()


class OpenCVCamera(_ThreadedCamera):
    """``cv2.VideoCapture(device)``: an index (``/dev/videoN``) or a path/URL; frames converted BGR -> RGB."""

    def __init__(self, cfg, clock: Callable[[], float] = time.monotonic, where: str = "rig"):
        super().__init__(f"opencv:{cfg.device}", cfg.timeout_s, clock)
        self.cfg, self.where = cfg, where
        self._cap: Any = None  # cv2.VideoCapture once opened

    def _open(self) -> None:
        try:
            import cv2
        except ImportError as exc:
            raise RigError(f"{self.where}: camera.kind opencv needs opencv ({exc}); pip install 'soundact[robot]'") from None
        self._cv2 = cv2
        cap = cv2.VideoCapture(self.cfg.device)
        if not cap.isOpened():
            raise RigError(f"{self.where}: camera.device: OpenCV cannot open {self.cfg.device!r} (not connected, "
                           "busy, or no permission for /dev/video*)")
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.cfg.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.cfg.height)
        cap.set(cv2.CAP_PROP_FPS, self.cfg.fps)
        self._cap = cap

    def _grab(self):
        ok, bgr = self._cap.read()
        if not ok:  # end of a file, or a camera gone: stop delivering (the loop's timeout names it)
            self._stop.wait(0.01)
            return None
        return self._cv2.cvtColor(bgr, self._cv2.COLOR_BGR2RGB)

    def _release(self) -> None:
        if self._cap is not None:
            self._cap.release()


class RealSenseCamera(_ThreadedCamera):
    """An Intel RealSense (the paper's D405) colour stream through pyrealsense2; ``device`` is a serial number."""

    def __init__(self, cfg, clock: Callable[[], float] = time.monotonic, where: str = "rig"):
        super().__init__(f"realsense:{cfg.device or 'default'}", cfg.timeout_s, clock)
        self.cfg, self.where = cfg, where
        self._pipe: Any = None  # rs.pipeline once opened

    def _open(self) -> None:
        try:
            import pyrealsense2 as rs
        except ImportError as exc:
            raise RigError(f"{self.where}: camera.kind realsense needs pyrealsense2 ({exc}); "
                           "pip install 'soundact[robot]'") from None
        self._rs = rs
        serials = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
        want = str(self.cfg.device) if self.cfg.device not in ("", 0) else None
        if not serials or (want is not None and want not in serials):
            raise RigError(f"{self.where}: camera.device: no RealSense {want or ''} connected "
                           f"(connected: {', '.join(serials) or 'none'})")
        config = rs.config()
        if want is not None:
            config.enable_device(want)
        config.enable_stream(rs.stream.color, self.cfg.width, self.cfg.height, rs.format.rgb8, self.cfg.fps)
        self._pipe = rs.pipeline()
        try:
            self._pipe.start(config)
        except RuntimeError as exc:
            raise RigError(f"{self.where}: camera: the RealSense refuses {self.cfg.width}x{self.cfg.height} at "
                           f"{self.cfg.fps} fps ({exc})") from None

    def _grab(self):
        try:
            frames = self._pipe.wait_for_frames(int(self.timeout_s * 1000))
        except RuntimeError:  # no frame within the timeout: keep trying until the loop gives up
            return None
        color = frames.get_color_frame()
        return np.asanyarray(color.get_data()).copy() if color else None

    def _release(self) -> None:
        if self._pipe is not None:
            self._pipe.stop()


class FakeCamera(FedSource):
    """Frames pushed by the caller. ``fail_after=N`` drops every frame after the N-th (a camera that stops)."""

    def __init__(self, name: str = "fake camera", timeout_s: float = 0.5, fail_after: int | None = None):
        super().__init__()
        self.name, self.timeout_s, self.fail_after = name, float(timeout_s), fail_after
        self.delivered = 0

    def push(self, t: float, image: np.ndarray) -> None:
        if self.fail_after is not None and self.delivered >= self.fail_after:
            return
        self.delivered += 1
        self._feed(t, np.asarray(image))


def open_camera(cfg, clock: Callable[[], float] = time.monotonic, where: str = "rig"):
    cls = OpenCVCamera if cfg.kind == "opencv" else RealSenseCamera
    return cls(cfg, clock=clock, where=where)
