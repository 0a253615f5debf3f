"""The live streams of a rig, aligned the way the synchroniser aligned the training data.

Each stream reaches the host late by its own latency (the rig's ``sync.latency``): an item stamped ``t`` happened
at ``t - latency``. The synchroniser gave step ``k`` of a recording the frame at or before ``t_k``, the audio up to
``t_k`` and the pose at ``t_k``, all in event time. Live, the newest instant every stream has reached is
``t_ref = now - max(latencies)``, so the observation of a control step is taken at ``t_ref``: the latest frame
whose corrected time is ``<= t_ref``, the audio samples whose corrected time is ``< t_ref`` (since the previous
step's), and the pose interpolated at ``t_ref``. Without latencies ``t_ref`` is now.

A camera whose newest frame arrived more than its ``timeout_s`` ago raises :class:`~.errors.CameraTimeoutError`;
audio likewise (:class:`~.errors.AudioDeviceError`). A step whose streams do not reach ``t_ref`` yet raises
:class:`~.errors.NotReady` (the loop waits and retries, up to a deadline).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Protocol

import numpy as np

from .arm import ArmState
from .drift import StampedStream
from .errors import AudioDeviceError, CameraTimeoutError, NotReady


class StampedSource(Protocol):
    """What every live source offers the loop (a camera, a stereo capture): items stamped with host time."""

    def start(self) -> None: ...

    def poll(self) -> list[tuple[float, np.ndarray]]: ...

    def close(self) -> None: ...


class FedSource:
    """A source the caller feeds (the simulator rig, tests): what was pushed since the last :meth:`poll`."""

    def __init__(self) -> None:
        self._pending: list[tuple[float, np.ndarray]] = []
        self.closed = False

    def _feed(self, t: float, item: np.ndarray) -> None:
        self._pending.append((float(t), item))

    def start(self) -> None:
        pass

    def poll(self) -> list[tuple[float, np.ndarray]]:
        out, self._pending = self._pending, []
        return out

    def close(self) -> None:
        self.closed = True

_EPS = 1e-9


class LiveStreams:
    def __init__(self, camera, audio, arm, latency: dict[str, float], *, state_dim: int, tap=None,
                 audio_timeout_s: float = 0.5, history_s: float = 2.0, audio_max_gap: float = 0.1):
        self.camera, self.audio, self.arm = camera, audio, arm
        self.latency = {k: float(latency.get(k, 0.0)) for k in ("video", "audio", "pose", "gripper")}
        self.lag = max(self.latency.values())
        self.state_dim, self.tap = int(state_dim), tap
        self.audio_timeout_s, self.history_s, self.audio_max_gap = audio_timeout_s, history_s, audio_max_gap
        self.reset_episode()

    def start(self) -> None:
        self.camera.start()
        self.audio.start()

    def close(self) -> None:
        for dev in (self.camera, self.audio):
            try:
                dev.close()
            except Exception:  # noqa: BLE001 - closing the other device matters more than this one's error
                pass

    def reset_episode(self) -> None:
        """Forget the previous episode's items (a simulator restarts its streams at a reset)."""
        for dev in (self.camera, self.audio):
            try:
                dev.poll()
            except Exception:  # noqa: BLE001 - a failing device is reported by the next observe
                pass
        self.frames: deque = deque()  # (corrected time, image)
        self.poses: deque = deque()  # (corrected time, ArmState)
        self.sound = StampedStream(self.audio.channels, self.audio.rate, name="audio",
                                   keep_s=max(4.0, 2 * self.history_s), max_gap=self.audio_max_gap)
        self.cursor: int | None = None
        self.last_frame_arrival: float | None = None
        self.last_audio_arrival: float | None = None

    # -- draining ------------------------------------------------------------------------------------------
    def _drain(self, now: float) -> None:
        for t, img in self.camera.poll():
            self.frames.append((t - self.latency["video"], img))
            self.last_frame_arrival = t
            if self.tap is not None:
                self.tap.frame(t, img)
        for t, block in self.audio.poll():
            self.sound.add(t - self.latency["audio"], block, arrival=t)
            self.last_audio_arrival = t
            if self.tap is not None:
                self.tap.audio(t, block)
        state = self.arm.read_state()
        self.poses.append((now - self.latency["pose"], state))
        if self.tap is not None:
            self.tap.pose(now, state)
        if self.last_frame_arrival is not None and now - self.last_frame_arrival > self.camera.timeout_s + _EPS:
            raise CameraTimeoutError(
                f"camera {self.camera.name!r} delivered no frame for {now - self.last_frame_arrival:.3f} s "
                f"(timeout {self.camera.timeout_s} s): unplugged, stalled or out of bandwidth"
            )
        if self.last_audio_arrival is not None and now - self.last_audio_arrival > self.audio_timeout_s + _EPS:
            raise AudioDeviceError(
                f"audio {getattr(self.audio, 'name', 'stream')!r} delivered nothing for "
                f"{now - self.last_audio_arrival:.3f} s (timeout {self.audio_timeout_s} s)"
            )

    def flush(self, now: float) -> None:
        """Take in (and hand to the tap) whatever has arrived, without making an observation."""
        self._drain(now)

    # -- selection -------------------------------------------------------------------------------------------
    def _frame(self, t_ref: float) -> np.ndarray:
        best = None
        for t, img in self.frames:
            if t <= t_ref + _EPS:
                best = (t, img)
        if best is None:
            raise NotReady(f"no camera frame at or before t_ref (have {len(self.frames)} newer ones)")
        while len(self.frames) > 1 and self.frames[0][0] < best[0] - self.history_s:
            self.frames.popleft()
        return best[1]

    def _pose(self, t_ref: float) -> ArmState:
        ps = self.poses
        if t_ref >= ps[-1][0] - _EPS:
            state = ps[-1][1]
        elif t_ref < ps[0][0] - _EPS:
            raise NotReady("no pose sample that old yet")
        else:
            for (ta, a), (tb, b) in zip(list(ps)[:-1], list(ps)[1:]):
                if ta - _EPS <= t_ref <= tb + _EPS:
                    w = 0.0 if tb - ta < _EPS else (t_ref - ta) / (tb - ta)
                    pos = (1 - w) * np.asarray(a.position) + w * np.asarray(b.position)
                    quat = None
                    if a.orientation is not None and b.orientation is not None:
                        qb = np.asarray(b.orientation) * (1 if np.dot(a.orientation, b.orientation) >= 0 else -1)
                        quat = (1 - w) * np.asarray(a.orientation) + w * qb  # nlerp: steps are small
                        quat = quat / np.linalg.norm(quat)
                    state = ArmState(pos, quat, a.gripper)  # the gripper is held, as the synchroniser does
                    break
        while len(ps) > 2 and ps[1][0] < t_ref - self.history_s:
            ps.popleft()
        return state

    def _audio(self, t_ref: float) -> tuple[np.ndarray, int]:
        s = self.sound
        if not s.clock.ready:
            raise NotReady("no audio yet")
        end = int(math.ceil(float(s.clock.index_at(t_ref)) - 1e-6))
        if end > s.end:
            raise NotReady(f"audio reaches {float(s.clock.time_of(s.end)):.4f} s, the step needs {t_ref:.4f} s")
        start = s.base if self.cursor is None else self.cursor
        if end <= start:
            raise NotReady("no new audio since the previous step")
        return s.read(start, end), end

    def observe(self, now: float) -> tuple[dict, float]:
        """The observation of the control step at host time ``now`` and its reference time ``t_ref``."""
        self._drain(now)
        t_ref = now - self.lag
        image = self._frame(t_ref)
        state = self._pose(t_ref).vector(self.state_dim)
        block, end = self._audio(t_ref)
        self.cursor = end  # only now: a step that was not ready takes nothing
        return {"image": image, "state": state, "audio": block}, t_ref

    def describe(self, now: float) -> str:
        """Where each stream stands (for a message when a step never becomes ready)."""
        f = f"{self.frames[-1][0]:.3f}" if self.frames else "none"
        a = f"{float(self.sound.clock.time_of(self.sound.end)):.3f}" if self.sound.clock.ready else "none"
        return (f"now {now:.3f} s, t_ref {now - self.lag:.3f} s; newest frame (corrected) {f}, audio up to {a}; "
                f"rig latencies {self.latency}")
