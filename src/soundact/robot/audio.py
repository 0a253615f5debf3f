"""Stereo capture with sounddevice into timestamped blocks ``(host time of the first sample, float32 [2, n])``.

Two layouts:

- :class:`InterfaceCapture`: two inputs of one multichannel interface (the paper's two condenser mics into a
  Behringer UMC404HD). One clock: the two channels are sample-aligned by construction.
- :class:`TwoDeviceCapture`: two separate USB microphones, two clocks. Each stream's blocks are mapped to host
  time (:class:`~.drift.ClockModel`, rate fitted over a sliding window); the right stream is resampled onto the
  left one's sample grid with a fractional (windowed-sinc) resampler, so the pair stays aligned as the clocks drift.

The library boundary is ``backend``: :class:`SoundDeviceBackend` wraps ``sounddevice`` (imported when first used);
:class:`FakeAudioBackend` offers the same three calls (``query_devices``, ``check_input_settings``,
``InputStream`` whose callback gets ``(indata [frames, channels], frames, time_info, status)`` as sounddevice's
does), with simulated devices that may drift, jitter or run at another rate. Devices are checked against the rig
when a capture is built: an unknown device, one without the channels asked for, or one that does not record at
the rig's rate is a :class:`~.errors.RigError` naming the field.
"""

from __future__ import annotations

import logging
import queue
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Protocol

import numpy as np

from .drift import StampedStream, fractional_read, readable
from .errors import RigError
from .streams import FedSource, StampedSource

log = logging.getLogger(__name__)


class AudioSource(StampedSource, Protocol):
    """What the loop reads: stereo blocks stamped with host time."""

    rate: int
    channels: int


# -- backends ----------------------------------------------------------------------------------------------------
class SoundDeviceBackend:
    """The real library: ``sounddevice`` (PortAudio), imported on first use (``pip install soundact[robot]``)."""

    def __init__(self):
        try:
            import sounddevice
        except (ImportError, OSError) as exc:  # OSError: the PortAudio library itself is missing
            raise RigError(
                f"audio capture needs sounddevice and PortAudio ({exc}); pip install 'soundact[robot]' "
                "(and on Debian/Ubuntu: apt install libportaudio2)"
            ) from None
        self.sd = sounddevice

    def query_devices(self) -> list[dict]:
        return [dict(d) for d in self.sd.query_devices()]

    def check_input_settings(self, device, channels, samplerate) -> None:
        self.sd.check_input_settings(device=device, channels=channels, samplerate=samplerate, dtype="float32")

    def InputStream(self, **kwargs):  # noqa: N802 - sounddevice's name
        return self.sd.InputStream(dtype="float32", **kwargs)


@dataclass
class FakeAudioDevice:
    """A simulated input device. ``signal(t) -> [len(t), channels]`` is what it hears at true times ``t``."""

    name: str
    max_input_channels: int = 2
    samplerates: tuple[int, ...] = (48000,)
    drift_ppm: float = 0.0  # its crystal against the host clock
    true_rate: float | None = None  # a device that really runs at another rate than it was opened at
    start_delay: float = 0.0  # seconds after start() before its first sample
    jitter_s: float = 0.0  # random error of the ADC times it reports
    signal: Callable[[np.ndarray], np.ndarray] | None = None
    seed: int = 0


class FakePortAudioError(Exception):
    """What the fake backend raises where PortAudio would (bad settings); the rig check turns it into a RigError."""


class FakeInputStream:
    """Calls ``callback(indata, frames, time_info, status)`` like a sounddevice InputStream, when the backend is
    advanced (simulated time, no thread)."""

    def __init__(self, backend, device: FakeAudioDevice, channels, samplerate, blocksize, callback):
        self.backend, self.device, self.callback = backend, device, callback
        self.channels, self.samplerate, self.blocksize = int(channels), float(samplerate), int(blocksize)
        rate = device.true_rate if device.true_rate is not None else self.samplerate
        self._rate = rate * (1 + device.drift_ppm * 1e-6)
        self._rng = np.random.default_rng(device.seed)
        self.active = False
        self.closed = False
        self._t_start = 0.0  # set by start(); nothing is delivered before
        self._sent = 0

    @property
    def time(self) -> float:
        return self.backend.clock.now()

    def start(self) -> None:
        self.active = True
        self._t_start = self.backend.clock.now() + self.device.start_delay

    def stop(self) -> None:
        self.active = False

    def close(self) -> None:
        self.active, self.closed = False, True

    def _deliver(self, now: float) -> None:
        while self.active:
            t_first = self._t_start + self._sent / self._rate
            t_last = t_first + (self.blocksize - 1) / self._rate
            if t_last > now:
                return
            ts = t_first + np.arange(self.blocksize) / self._rate
            sig = self.device.signal
            data = sig(ts) if sig is not None else 0.01 * self._rng.standard_normal((self.blocksize, self.device.max_input_channels))
            data = np.asarray(data, np.float32)[:, : self.channels]
            adc = t_first + (self._rng.normal(0.0, self.device.jitter_s) if self.device.jitter_s else 0.0)
            info = SimpleNamespace(inputBufferAdcTime=adc, currentTime=now)
            self._sent += self.blocksize
            self.callback(data, self.blocksize, info, SimpleNamespace(input_overflow=False))


class FakeAudioBackend:
    """Simulated devices on a shared clock; :meth:`advance` delivers every block whose last sample has passed."""

    def __init__(self, devices: list[FakeAudioDevice], clock):
        self.devices = list(devices)
        self.clock = clock
        self.streams: list[FakeInputStream] = []

    def query_devices(self) -> list[dict]:
        return [{"name": d.name, "index": i, "max_input_channels": d.max_input_channels,
                 "default_samplerate": float(d.samplerates[0])} for i, d in enumerate(self.devices)]

    def check_input_settings(self, device, channels, samplerate) -> None:
        d = self.devices[device]
        if channels > d.max_input_channels:
            raise FakePortAudioError("Invalid number of channels [PaErrorCode -9998]")
        if int(samplerate) not in d.samplerates:
            raise FakePortAudioError("Invalid sample rate [PaErrorCode -9997]")

    def InputStream(self, *, device, channels, samplerate, blocksize, callback, **_):  # noqa: N802
        self.check_input_settings(device, channels, samplerate)
        s = FakeInputStream(self, self.devices[device], channels, samplerate, blocksize, callback)
        self.streams.append(s)
        return s

    def advance(self, now: float | None = None) -> None:
        now = self.clock.now() if now is None else now
        for s in self.streams:
            s._deliver(now)


# -- device lookup -------------------------------------------------------------------------------------------------
def resolve_input(backend, spec, channels_needed: int, rate: int, where: str) -> tuple[int, str]:
    """The device index for ``spec`` (an index or part of a name), checked for channels and rate."""
    devices = backend.query_devices()
    inputs = [(i, d) for i, d in enumerate(devices) if d.get("max_input_channels", 0) > 0]
    listing = "; ".join(f"{i}: {d['name']!r} ({d['max_input_channels']} ch, {d.get('default_samplerate', 0):.0f} Hz)"
                        for i, d in inputs) or "none"
    if isinstance(spec, int):
        match = [(i, d) for i, d in inputs if i == spec]
    else:
        exact = [(i, d) for i, d in inputs if d["name"] == spec]
        match = exact or [(i, d) for i, d in inputs if str(spec).lower() in d["name"].lower()]
    if not match:
        raise RigError(f"{where}: no input device {spec!r}; input devices: {listing}")
    if len(match) > 1:
        raise RigError(f"{where}: {spec!r} matches several input devices ({', '.join(repr(d['name']) for _, d in match)}); "
                       "give the full name or the index")
    index, dev = match[0]
    if channels_needed > dev["max_input_channels"]:
        raise RigError(f"{where}: device {dev['name']!r} has {dev['max_input_channels']} input channel(s), the rig "
                       f"needs input {channels_needed}")
    try:
        backend.check_input_settings(index, channels_needed, rate)
    except Exception as exc:  # noqa: BLE001 - PortAudio's error, re-raised with the rig's field
        raise RigError(f"{where}: device {dev['name']!r} cannot record {channels_needed} channel(s) at {rate} Hz "
                       f"(its default rate is {dev.get('default_samplerate', 0):.0f} Hz; the driver says: {exc})") from None
    return index, dev["name"]


def _host_time_of_first(clock, frames: int, rate: float, time_info) -> float:
    """Host time of a callback's first sample: PortAudio's ADC time mapped onto the host clock."""
    now = clock()
    adc = getattr(time_info, "inputBufferAdcTime", 0.0) or 0.0
    cur = getattr(time_info, "currentTime", 0.0) or 0.0
    if adc > 0 and cur > 0:
        return now - (cur - adc)
    return now - frames / rate  # some host APIs report no times: the block ended about now


class _Stream:
    """One sounddevice stream whose callback queues (host time, block [C, n]) for the loop's thread."""

    def __init__(self, backend, index, name, open_channels, pick, rate, blocksize, clock):
        self.name, self.rate, self.clock = name, rate, clock
        self.pick = list(pick)
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        self.overflows = 0
        self.stream = backend.InputStream(device=index, channels=open_channels, samplerate=rate,
                                          blocksize=blocksize, callback=self._callback)

    def _callback(self, indata, frames, time_info, status) -> None:
        if getattr(status, "input_overflow", False):
            self.overflows += 1  # samples were lost: the gap shows in the stamps and is filled with silence
        t = _host_time_of_first(self.clock, frames, self.rate, time_info)
        self.q.put((t, np.array(indata[:, self.pick].T, dtype=np.float32)))

    def drain(self) -> list[tuple[float, np.ndarray]]:
        out = []
        while True:
            try:
                out.append(self.q.get_nowait())
            except queue.Empty:
                return out


class InterfaceCapture:
    """Two inputs of one interface: blocks straight from its callback (one clock, nothing to correct)."""

    channels = 2

    def __init__(self, cfg, backend=None, clock: Callable[[], float] = time.monotonic, where: str = "rig"):
        backend = backend or SoundDeviceBackend()
        self.rate = int(cfg.sample_rate)
        need = max(cfg.channels)
        index, name = resolve_input(backend, cfg.device, need, self.rate, f"{where}: audio.device")
        self.name = name
        self._s = _Stream(backend, index, name, need, [c - 1 for c in cfg.channels], self.rate, cfg.block_size, clock)

    def start(self) -> None:
        self._s.stream.start()

    def poll(self) -> list[tuple[float, np.ndarray]]:
        return self._s.drain()

    def close(self) -> None:
        try:
            self._s.stream.stop()
        finally:
            self._s.stream.close()


class TwoDeviceCapture:
    """Two USB microphones on two clocks; the output is on the left one's clock, the right one resampled onto it.

    ``offset_s`` of each mic is subtracted from its stamps (a fixed lag between the two, from the clap test).
    ``drift_ppm`` tells how far apart the two clocks run (right against left).
    """

    channels = 2

    def __init__(self, cfg, backend=None, clock: Callable[[], float] = time.monotonic, where: str = "rig"):
        backend = backend or SoundDeviceBackend()
        self.rate = int(cfg.sample_rate)
        self._mics = []
        for side in ("left", "right"):
            mic = getattr(cfg, side)
            index, name = resolve_input(backend, mic.device, mic.channel, self.rate, f"{where}: audio.{side}.device")
            s = _Stream(backend, index, name, mic.channel, [mic.channel - 1], self.rate, cfg.block_size, clock)
            buf = StampedStream(1, self.rate, name=f"audio.{side} ({name})", window_s=cfg.drift_window_s,
                                keep_s=max(4.0, 4 * cfg.block_size / self.rate))
            self._mics.append((s, buf, float(mic.offset_s)))
        if self._mics[0][0].name == self._mics[1][0].name and cfg.left.device == cfg.right.device:
            log.info("two_devices audio: both mics are the same device %r; an 'interface' rig is simpler",
                     self._mics[0][0].name)
        self._next: int | None = None  # the next left-clock index to output

    @property
    def drift_ppm(self) -> float:
        (_, left, _), (_, right, _) = self._mics
        return (right.clock.rate / left.clock.rate - 1) * 1e6

    def start(self) -> None:
        for s, _, _ in self._mics:
            s.stream.start()

    def poll(self) -> list[tuple[float, np.ndarray]]:
        for s, buf, off in self._mics:
            for t, block in s.drain():
                buf.add(t - off, block)
        (_, left, _), (_, right, _) = self._mics
        if not (left.clock.ready and right.clock.ready):
            return []
        lo_r, hi_r = readable(right.base, right.end)
        start = self._next
        if start is None:  # the first left sample whose time the right stream already covers
            start = int(np.ceil(left.clock.index_at(right.clock.time_of(lo_r))))
            start = max(start, left.base)
        stop = left.end
        if stop <= start:
            return []
        pos = right.clock.index_at(left.clock.time_of(np.arange(start, stop)))
        ok = pos <= hi_r
        n = int(np.argmin(ok)) if not ok.all() else len(ok)  # up to the first the right stream does not cover yet
        if n == 0:
            return []
        if pos[0] < lo_r:  # older than the right stream holds (it restarted or lagged far): silence there
            pos = np.maximum(pos, lo_r)
        r = fractional_read(right.buf, right.base, pos[:n])
        l_ = left.read(start, start + n)
        t0 = float(left.clock.time_of(start))
        self._next = start + n
        return [(t0, np.concatenate([l_, r], axis=0))]

    def close(self) -> None:
        for s, _, _ in self._mics:
            try:
                s.stream.stop()
            finally:
                s.stream.close()


class FedAudio(FedSource):
    """An audio source fed by the caller (the simulator rig, tests): ``push(t_first, block)``."""

    channels = 2

    def __init__(self, rate: int, name: str = "fed audio"):
        super().__init__()
        self.rate, self.name = int(rate), name

    def push(self, t_first: float, block: np.ndarray) -> None:
        self._feed(t_first, np.asarray(block, np.float32))


def open_audio(cfg, backend=None, clock: Callable[[], float] = time.monotonic, where: str = "rig"):
    """The capture a rig's ``audio`` section asks for."""
    cls = InterfaceCapture if cfg.kind == "interface" else TwoDeviceCapture
    return cls(cfg, backend=backend, clock=clock, where=where)
