"""Sample clocks against host time, and a fractional resampler for two microphones on two clocks.

A stream's blocks arrive stamped with the host time of their first sample (jittered by the driver). The sample
clock is trusted between blocks: :class:`ClockModel` fits ``host_time = t0 + index / rate`` over a sliding window
(the rate from sample counts vs host time, least squares, once the window spans enough seconds to beat the jitter),
so every sample gets a host time without the jitter and with the device's drift against the host clock.

Two USB microphones each have their own crystal (tens of ppm apart: a sample every few seconds). Their two models
map both onto host time; :func:`fractional_read` then reads one stream at the fractional positions where the other's
samples fall (a Kaiser-windowed sinc, exact for DC, good to a few 1e-3 below a quarter of the rate), so the two
channels stay sample-aligned however long the recording.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from .errors import AudioDeviceError

HALF_TAPS = 16  # the interpolator reads 2 * HALF_TAPS samples around each position
_KAISER_BETA = 8.0


class ClockModel:
    """``index <-> host time`` for one sample stream, refitted as blocks arrive.

    ``nominal_rate`` is what the rig says; the fitted rate must stay within ``tolerance`` (relative) of it, else
    the device runs at another rate than the rig says (an :class:`AudioDeviceError`).
    """

    def __init__(self, nominal_rate: float, *, window_s: float = 10.0, min_fit_s: float = 2.0,
                 tolerance: float = 0.01, name: str = "audio"):
        self.nominal = float(nominal_rate)
        self.window_s, self.min_fit_s, self.tolerance = float(window_s), float(min_fit_s), float(tolerance)
        self.name = name
        self._obs: deque[tuple[float, float]] = deque()  # (index of a block's first sample, its host time)
        self._anchor: tuple[float, float] | None = None  # sums are kept relative to it (precision)
        self._sums = np.zeros(5)  # n, i, t, ii, it over the window
        self._adds = 0
        self.rate = self.nominal
        self._t0: float | None = None  # host time of index 0

    def _term(self, i: float, t: float) -> np.ndarray:
        assert self._anchor is not None  # set by the first add()
        di, dt = i - self._anchor[0], t - self._anchor[1]
        return np.array([1.0, di, dt, di * di, di * dt])

    def _resum(self) -> None:
        self._anchor = self._obs[-1]
        self._sums = sum((self._term(i, t) for i, t in self._obs), np.zeros(5))

    def add(self, index: int, t: float) -> None:
        obs = (float(index), float(t))
        self._obs.append(obs)
        if self._anchor is None:
            self._anchor = obs
        self._sums += self._term(*obs)
        while len(self._obs) > 2 and self._obs[-1][1] - self._obs[0][1] > self.window_s:
            self._sums -= self._term(*self._obs.popleft())
        self._adds += 1
        if self._adds % 1000 == 0:  # running sums drift with rounding: recompute now and then
            self._resum()
        n, si, st, sii, sit = self._sums
        span = self._obs[-1][1] - self._obs[0][1]
        rate = self.nominal
        var = sii / n - (si / n) ** 2
        if span >= self.min_fit_s and n >= 3 and var > 0:
            slope = (sit / n - si * st / n / n) / var  # seconds per sample
            if slope > 0:
                rate = 1.0 / slope
            if abs(rate / self.nominal - 1) > self.tolerance:
                raise AudioDeviceError(
                    f"{self.name}: the device delivers about {rate:.0f} samples/s of host time, but the rig says "
                    f"{self.nominal:.0f} Hz (set the rig's sample_rate to the device's, or check the device)"
                )
        self.rate = rate
        # the line through the window's centroid with this slope
        self._t0 = self._anchor[1] + st / n - (self._anchor[0] + si / n) / rate

    @property
    def ready(self) -> bool:
        return self._t0 is not None

    def predicted(self, index: float) -> float:
        """Host time where the model (before the next ``add``) expects sample ``index``."""
        return self.time_of(index)

    def time_of(self, index):
        if self._t0 is None:
            raise AudioDeviceError(f"{self.name}: no audio received yet")
        return self._t0 + np.asarray(index, dtype=np.float64) / self.rate

    def index_at(self, t):
        if self._t0 is None:
            raise AudioDeviceError(f"{self.name}: no audio received yet")
        return (np.asarray(t, dtype=np.float64) - self._t0) * self.rate


class StampedStream:
    """Samples ``[C, n]`` of one device with their :class:`ClockModel`; dropouts become silence.

    A block stamped later than the model expects by more than ``jitter`` seconds (default: half a block) follows
    a dropout (an overflow lost samples): up to ``max_gap`` seconds are filled with zeros so the sample count keeps
    matching host time; a longer one is an :class:`AudioDeviceError`. ``keep_s`` seconds are held.
    """

    def __init__(self, channels: int, rate: float, *, name: str = "audio", keep_s: float = 4.0,
                 jitter: float | None = None, max_gap: float = 0.1, window_s: float = 10.0):
        self.channels, self.rate, self.name = int(channels), float(rate), name
        self.clock = ClockModel(rate, window_s=window_s, name=name)
        self.keep = int(math.ceil(keep_s * rate))
        self.jitter, self.max_gap = jitter, float(max_gap)
        self._data = np.zeros((self.channels, 2 * self.keep + 1), np.float32)
        self._len = 0
        self.base = 0  # global index of buf[:, 0]
        self.gaps = 0
        self.last_arrival: float | None = None
        self._late = 0.0  # the previous block's lateness against the model

    @property
    def buf(self) -> np.ndarray:
        """The samples held, ``[C, n]`` (a view), global index ``base`` first."""
        return self._data[:, : self._len]

    @property
    def end(self) -> int:
        """Global index one past the newest sample."""
        return self.base + self.buf.shape[1]

    def add(self, t: float, block: np.ndarray, arrival: float | None = None) -> None:
        block = np.asarray(block, dtype=np.float32)
        if block.ndim != 2 or block.shape[0] != self.channels or block.shape[1] == 0:
            raise AudioDeviceError(f"{self.name}: expected blocks [{self.channels}, n>0], got {list(block.shape)}")
        n = block.shape[1]
        if self.clock.ready:
            late = t - float(self.clock.predicted(self.end))
            thr = self.jitter if self.jitter is not None else 0.5 * n / self.rate
            # a dropout is a step in the lateness; a steady creep is a wrong rate, which the fit reports
            step, self._late = late - self._late, late
            if step > thr:
                missing = int(round(step * self.rate))
                if missing / self.rate > self.max_gap:
                    raise AudioDeviceError(
                        f"{self.name}: {missing / self.rate:.3f} s of audio missing (longest filled gap "
                        f"{self.max_gap:.3f} s): the device stalled or dropped samples"
                    )
                self._append(np.zeros((self.channels, missing), np.float32))
                self.gaps += 1
                self._late -= missing / self.rate
        self.clock.add(self.end, t)
        self._append(block)
        self.last_arrival = t if arrival is None else arrival

    def _append(self, x: np.ndarray) -> None:
        n = x.shape[1]
        if n >= self.keep:
            self.base += self._len + n - self.keep
            self._data[:, : self.keep] = x[:, -self.keep:]
            self._len = self.keep
            return
        if self._len + n > self._data.shape[1]:  # full: keep the newest keep - n samples, at the front
            k = self.keep - n
            self.base += self._len - k
            self._data[:, :k] = self._data[:, self._len - k: self._len]
            self._len = k
        self._data[:, self._len: self._len + n] = x
        self._len += n

    def read(self, start: int, stop: int) -> np.ndarray:
        """Samples ``[start, stop)`` (global indices); the part before what is held reads as zeros."""
        lo = max(start, self.base)
        out = np.zeros((self.channels, max(0, stop - start)), np.float32)
        if stop > lo:
            out[:, lo - start:] = self.buf[:, lo - self.base:stop - self.base]
        return out


_PHASES = 1024  # the kernel is tabulated at this many fractional phases and interpolated between them


def _make_table() -> np.ndarray:
    k = np.arange(-HALF_TAPS + 1, HALF_TAPS + 1)
    frac = np.arange(_PHASES + 1) / _PHASES
    d = k[None, :] - frac[:, None]
    win = np.i0(_KAISER_BETA * np.sqrt(np.clip(1 - (d / HALF_TAPS) ** 2, 0, None))) / np.i0(_KAISER_BETA)
    w = np.sinc(d) * win
    return w / w.sum(axis=1, keepdims=True)  # unit DC gain at every phase


_TABLE = _make_table()


def _weights(frac: np.ndarray) -> np.ndarray:
    """Windowed-sinc weights for offsets ``-HALF_TAPS + 1 .. HALF_TAPS`` around ``floor(p)``, ``frac = p - floor(p)``."""
    x = frac * _PHASES
    j = np.minimum(x.astype(np.int64), _PHASES - 1)
    a = (x - j)[:, None]
    return (1 - a) * _TABLE[j] + a * _TABLE[j + 1]


def fractional_read(x: np.ndarray, base: int, positions: np.ndarray) -> np.ndarray:
    """``x`` (``[C, n]``, global index ``base`` at column 0) read at fractional global ``positions``.

    Every position needs ``HALF_TAPS`` samples held on each side (the caller checks ``positions`` against
    :func:`readable`).
    """
    p = np.asarray(positions, dtype=np.float64)
    i0 = np.floor(p).astype(np.int64)
    w = _weights(p - i0)
    idx = i0[:, None] + np.arange(-HALF_TAPS + 1, HALF_TAPS + 1)[None, :] - base
    return np.einsum("cnk,nk->cn", x[:, idx], w).astype(np.float32)


def readable(base: int, end: int) -> tuple[float, float]:
    """The range of positions :func:`fractional_read` can read from samples ``[base, end)``."""
    return base + HALF_TAPS - 1, end - HALF_TAPS - 1
