"""Stereo propagation from static sources to two microphones that move with the end effector.

For each source and microphone the renderer sums a direct path and the six first-order reflections of a shoebox room
(image sources), each with

- propagation delay r / c, read from the source signal with a cubic (Lagrange) fractional delay;
- spherical spreading 1 / r;
- wall absorption (a reflection keeps sqrt(1 - absorption) of its amplitude);
- shadowing by the wrist body between the microphones: the Brown-Duda single-pole head-shadow model, a high shelf
  whose gain alpha(theta) is +6 dB facing the source and down to -20 dB behind the body; the shelf is applied as
  ``LP(x) + alpha * HP(x)`` with a complementary first-order split precomputed once per source;

plus a late diffuse tail (exponentially decaying noise at the room's Sabine RT60, independent per microphone and
position-independent as a diffuse field is) and microphone self-noise. Geometry is evaluated at both ends of each
50 ms block and interpolated per sample, so delays and gains are continuous across blocks (no clicks) while the arm
moves; the per-sample moving delay also gives the small Doppler shift of the real thing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal as sps

from .errors import SimError

SPEED_OF_SOUND = 343.0
# Brown & Duda (1998) head-shadow parameters
ALPHA_MIN = 0.1
THETA_MIN_DEG = 150.0
MIN_DISTANCE = 0.05  # below this the point-source 1/r law is capped
TAIL_FIELD_HZ = 2000.0  # the tail's spatial decorrelation is set at this frequency's wavelength (17 cm)


@dataclass(frozen=True)
class Room:
    """A shoebox room. ``table_origin`` is where the world origin (the table top's reference point) sits in the room."""

    size: tuple[float, float, float] = (6.0, 5.0, 3.0)
    table_origin: tuple[float, float, float] = (1.0, 2.5, 0.76)
    absorption: float = 0.35  # energy absorption coefficient of every wall (0 = mirror, 1 = anechoic)

    def __post_init__(self):
        size = tuple(float(v) for v in self.size)
        if len(size) != 3 or not all(math.isfinite(v) and 1.5 <= v <= 30.0 for v in size):
            raise SimError(f"room_size must be three lengths between 1.5 and 30 m (x, y, z), got {self.size!r}")
        origin = tuple(float(v) for v in self.table_origin)
        if len(origin) != 3:
            raise SimError(f"room table_origin must be (x, y, z) in metres, got {self.table_origin!r}")
        a = float(self.absorption)
        if not (0.01 <= a <= 1.0):
            raise SimError(f"room_absorption must be in [0.01, 1] (energy absorbed per reflection), got {self.absorption!r}")
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "table_origin", origin)
        object.__setattr__(self, "absorption", a)

    @classmethod
    def around_table(cls, size=(6.0, 5.0, 3.0), absorption: float = 0.35, table_height: float = 0.76) -> Room:
        """The table stands 1 m from the back wall (behind the robot), centred across the room."""
        size = tuple(float(v) for v in size)
        return cls(size=size, table_origin=(1.0, size[1] / 2 if len(size) > 1 else 0.0, table_height), absorption=absorption)

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        q = np.atleast_2d(points) + np.asarray(self.table_origin)
        return np.all((q >= margin) & (q <= np.asarray(self.size) - margin), axis=1)

    @property
    def volume(self) -> float:
        x, y, z = self.size
        return x * y * z

    @property
    def surface(self) -> float:
        x, y, z = self.size
        return 2 * (x * y + x * z + y * z)

    @property
    def rt60(self) -> float:
        """Sabine reverberation time (s)."""
        return 0.161 * self.volume / (self.surface * self.absorption)

    def image_sources(self, source: np.ndarray, table=None) -> tuple[np.ndarray, np.ndarray]:
        """First-order image sources of a source (world frame) and their amplitude factors: [6, 3] and [6].

        Mirrored in the x, y and z walls. ``table`` = ((x0, x1), (y0, y1)) is the table top at world z = 0: for a
        source above it the floor reflection is blocked by the table, which reflects instead (a hard top, 10 %
        absorption). A source less than 10 cm above the top (the clock on it) gets neither: its table reflection
        arrives with the direct sound and is part of how it radiates.
        """
        o = np.asarray(self.table_origin)
        src = np.asarray(source, dtype=float)
        q = src + o
        out = np.repeat(q[None], 6, axis=0)
        for axis in range(3):
            out[2 * axis, axis] = -q[axis]
            out[2 * axis + 1, axis] = 2 * self.size[axis] - q[axis]
        amp = np.full(6, math.sqrt(1.0 - self.absorption))
        world = out - o
        if table is not None:
            (x0, x1), (y0, y1) = table
            if x0 <= src[0] <= x1 and y0 <= src[1] <= y1 and src[2] >= 0.0:
                if src[2] >= 0.10:
                    world[4] = [src[0], src[1], -src[2]]  # mirrored in the table top instead of the floor
                    amp[4] = math.sqrt(0.9)
                else:
                    amp[4] = 0.0
        return world, amp

    @property
    def max_path(self) -> float:
        """An upper bound on any first-order path length inside the room."""
        return 3.0 * float(np.linalg.norm(self.size))


@dataclass
class Source:
    """A static point source: its mono signal (see :class:`StereoRenderer` for the time base), position and level."""

    signal: np.ndarray
    position: np.ndarray
    level: float  # amplitude gain at 1 m
    name: str = ""


def shadow_alpha(cos_theta: np.ndarray) -> np.ndarray:
    """Brown-Duda high-frequency gain for a microphone whose outward axis makes angle theta with the source."""
    theta = np.degrees(np.arccos(np.clip(cos_theta, -1.0, 1.0)))
    return (1 + ALPHA_MIN / 2) + (1 - ALPHA_MIN / 2) * np.cos(np.radians(theta / THETA_MIN_DEG * 180.0))


def _split_bands(x: np.ndarray, fs: int, body_radius: float) -> np.ndarray:
    """[2, n]: the low band LP(x) and its exact complement x - LP(x) for the shadow shelf at c / (pi * radius)."""
    w0 = SPEED_OF_SOUND / body_radius
    b, a = sps.bilinear([1.0], [1.0 / (2 * w0), 1.0], fs)
    lo = sps.lfilter(b, a, x.astype(np.float64))
    return np.stack([lo, x - lo]).astype(np.float32)


def _tail_ir(room: Room, fs: int, energy: float, rng: np.random.Generator, channels: int = 2) -> np.ndarray:
    """[channels, k] independent diffuse late-reverberation impulse responses, each of total energy ``energy``."""
    rt60 = room.rt60
    mean_free = 4 * room.volume / room.surface / SPEED_OF_SOUND  # s between reflections, on average
    t0 = 2 * mean_free
    n = int((t0 + min(rt60 / 2, 1.0)) * fs)  # to -30 dB: what is left beyond carries 0.1 % of the energy
    t = np.arange(n) / fs
    env = np.exp(-6.91 * t / rt60) * np.clip((t - t0) / 0.004, 0.0, 1.0)
    h = rng.standard_normal((channels, n)) * env
    h *= np.sqrt(energy / np.sum(h**2, axis=1, keepdims=True))
    return h


def pink_noise(n: int, rng: np.random.Generator, channels: int = 2) -> np.ndarray:
    """[channels, n] approximately 1/f noise of unit RMS (room tone): white noise through Kellet's 3-pole filter."""
    b = [0.049922035, -0.095993537, 0.050612699, -0.004408786]
    a = [1.0, -2.494956002, 2.017265875, -0.522189400]
    x = sps.lfilter(b, a, rng.standard_normal((channels, n + 2000)), axis=1)[:, 2000:]  # skip the filter's start-up
    return (x / x.std(axis=1, keepdims=True)).astype(np.float32)


class StereoRenderer:
    """Renders consecutive blocks of two-microphone audio while the end effector moves.

    Time base: output sample ``s`` (``s = 0`` is the episode start; the block before it, ``[-block, 0)``, is the
    observation at reset) reads a source signal at index ``offset + s - delay``. ``offset`` and the signal length a
    caller must provide are given by :meth:`required_length`.
    """

    def __init__(
        self,
        sources: list[Source],
        room: Room,
        mic_offsets: np.ndarray,
        *,
        fs: int = 48_000,
        block: int = 2400,
        n_blocks: int = 282,
        reverb: bool = True,
        shadow: bool = True,
        body_radius: float = 0.07,
        mic_noise: float = 1e-4,
        ambient_level: float = 5e-4,
        rng: np.random.Generator | None = None,
        interpolate: bool = True,
        ref_tip=(0.42, 0.0, 0.25),
        table=None,
    ):
        """One function on purpose: each argument checked, then the renderer's fixed tables built, in order."""
        self.fs, self.block, self.n_blocks = int(fs), int(block), int(n_blocks)
        self.room = room
        self.mic_offsets = np.asarray(mic_offsets, dtype=float)
        self.axes = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])  # outward axes: left mic faces +y, right -y
        self.shadow = shadow
        self.mic_noise = float(mic_noise)
        self.interpolate = interpolate
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.pad = self.delay_pad(room, fs)
        self.offset = self.pad + self.block
        need = self.required_length(room, fs, block, n_blocks)
        self.sources = sources
        self._bands, self._paths, self._refl, self._level = [], [], [], []
        for src in sources:
            if len(src.signal) < need:
                raise SimError(f"source {src.name!r}: signal has {len(src.signal)} samples, the renderer needs {need}")
            pos = np.asarray(src.position, dtype=float)
            if not room.contains(pos[None])[0]:
                raise SimError(f"source {src.name!r} at {pos.tolist()} (world, m) is outside the room {room.size}")
            x = np.asarray(src.signal[:need])
            # without shadowing the whole signal rides in the low band (gains are then equal for both bands)
            self._bands.append(_split_bands(x, fs, body_radius) if shadow else np.stack([x, np.zeros_like(x)]).astype(np.float32))
            images, amp = room.image_sources(pos, table)
            self._paths.append(np.vstack([pos[None], images]))
            self._refl.append(np.r_[1.0, amp])
            self._level.append(float(src.level))
        self._paths_arr = np.stack(self._paths) if sources else np.zeros((0, 7, 3))  # [S, 7, 3]
        self._amp = (np.stack(self._refl) * np.array(self._level)[:, None]) if sources else np.zeros((0, 7))
        # the late diffuse tails, one set per source. A diffuse field decorrelates within about half a wavelength,
        # so each microphone hears its own mixture of four independent tails, weighted by a smooth random field of
        # its position (two cos/sin pairs: the weights' squares always sum to 1, so the energy stays put). Moving
        # the arm therefore changes the tail's balance between the channels, as in a real room, instead of
        # freezing one random bias for the whole episode.
        self._tails, self._field = [], []
        if reverb and sources:
            # Sabine's diffuse energy at 1 m relative to the direct sound is 16 pi / A; the first-order images
            # carry part of it already, so the tail gets the rest (at least a fifth, the late part)
            diffuse = 16 * math.pi / (room.surface * room.absorption)
            mic_ref = np.asarray(ref_tip, dtype=float) + self.mic_offsets.mean(axis=0)
            d_img = np.linalg.norm(self._paths_arr[:, 1:] - mic_ref, axis=-1)
            k_field = 2 * math.pi * TAIL_FIELD_HZ / SPEED_OF_SOUND
            for k, src in enumerate(sources):
                first = float(np.sum((self._refl[k][1:] / np.maximum(d_img[k], MIN_DISTANCE)) ** 2))
                energy = max(0.2 * diffuse, diffuse - first) * src.level**2
                h = _tail_ir(room, fs, energy, self.rng, channels=4)
                x = np.asarray(src.signal[:need], dtype=np.float32)
                tail = sps.fftconvolve(x[None], h.astype(np.float32), axes=1)[:, :need]
                self._tails.append(tail.astype(np.float32))
                dirs = self.rng.standard_normal((2, 3))
                dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
                self._field.append((k_field * dirs, self.rng.uniform(0, 2 * np.pi, 2)))
        self._ambient = (ambient_level * pink_noise(need, self.rng)) if ambient_level > 0 else None
        self._gain = np.ones(len(sources))  # on/off per source (the clock stops when pressed)
        self._prev: tuple | None = None
        self._s0 = -self.block

    # -- sizes ------------------------------------------------------------------------------------------------------
    @staticmethod
    def delay_pad(room: Room, fs: int) -> int:
        return int(math.ceil(room.max_path / SPEED_OF_SOUND * fs)) + 8

    @classmethod
    def required_length(cls, room: Room, fs: int = 48_000, block: int = 2400, n_blocks: int = 282) -> int:
        """Samples every source signal must have: the delay margin, the reset block and ``n_blocks`` blocks."""
        return cls.delay_pad(room, fs) + block + n_blocks * block + 8

    # -- geometry ---------------------------------------------------------------------------------------------------
    def _geometry(self, tip: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Delays (samples), low-band and high-band gains, each [S, 2, 7], and the microphone positions [2, 3]."""
        mics = np.asarray(tip, dtype=float)[None] + self.mic_offsets  # [2, 3]
        diff = self._paths_arr[:, None] - mics[None, :, None]  # [S, 2, 7, 3]
        r = np.linalg.norm(diff, axis=-1)
        delay = r * (self.fs / SPEED_OF_SOUND)
        g = self._amp[:, None, :] / np.maximum(r, MIN_DISTANCE)
        if self.shadow:
            cos = np.einsum("smpk,mk->smp", diff, self.axes) / np.maximum(r, 1e-9)
            g_hi = g * shadow_alpha(cos)
        else:
            g_hi = g
        return delay, g, g_hi, mics

    # -- rendering --------------------------------------------------------------------------------------------------
    def start(self, tip: np.ndarray) -> np.ndarray:
        """The block before the episode start (the arm still at ``tip``); resets the time base."""
        self._s0 = -self.block
        self._prev = self._geometry(tip)
        return self._render(self._prev, self._prev, self._gain, self._gain)

    def step(self, tip_to: np.ndarray, mute: list[int] | None = None) -> np.ndarray:
        """The next block while the microphones move from where the last block ended to ``tip_to``."""
        if self._prev is None:
            raise RuntimeError("StereoRenderer.step() before start()")
        if self._s0 + self.block >= self.n_blocks * self.block:
            raise RuntimeError(
                f"the renderer was sized for {self.n_blocks} blocks after the start and they are used up "
                "(the episode ran past its limit; reset the environment)"
            )
        self._s0 += self.block
        new = self._geometry(tip_to)
        g0 = self._gain.copy()
        for k in mute or ():
            self._gain[k] = 0.0
        out = self._render(self._prev, new, g0, self._gain)
        self._prev = new
        return out

    def _tail_mix(self, k: int, mics0: np.ndarray, mics1: np.ndarray, u: np.ndarray) -> np.ndarray:
        """[2, n] source k's tail at the two microphones, its field phases interpolated across the block."""
        kvec, phase = self._field[k]
        th0 = mics0 @ kvec.T + phase  # [2 mics, 2 pairs]
        th1 = mics1 @ kvec.T + phase
        th = th0[..., None] + (th1 - th0)[..., None] * u  # [2, 2, n]
        w = np.stack([np.cos(th[:, 0]), np.sin(th[:, 0]), np.cos(th[:, 1]), np.sin(th[:, 1])], axis=1) / math.sqrt(2)
        seg = self._tails[k][:, self.offset + self._s0 : self.offset + self._s0 + len(u)]  # [4, n]
        return np.einsum("mkn,kn->mn", w, seg)

    def _render(self, a: tuple, b: tuple, gain0: np.ndarray, gain1: np.ndarray) -> np.ndarray:
        n, s0 = self.block, self._s0
        out = np.zeros((2, n), dtype=np.float64)
        if self.interpolate:
            u = np.arange(n) / n  # sample k of the block sits at fraction k / n between the two geometries
        else:
            u = np.ones(n)  # every sample at the block's end geometry: a step change at each boundary (clicks)
        base = self.offset + s0 + np.arange(n)
        for k in range(len(self.sources)):
            d0, d1 = a[0][k], b[0][k]  # [2, 7]
            delay = d0[..., None] + (d1 - d0)[..., None] * u  # [2, 7, n]
            pos = base - delay
            i = np.floor(pos).astype(np.int64)
            f = pos - i
            # third-order Lagrange weights for taps i-1, i, i+1, i+2
            fm1, fm2, fp1 = f - 1.0, f - 2.0, f + 1.0
            w = (-f * fm1 * fm2 / 6.0, fp1 * fm1 * fm2 / 2.0, -fp1 * f * fm2 / 2.0, fp1 * f * fm1 / 6.0)
            bands = self._bands[k]
            lo = np.zeros_like(f)
            hi = np.zeros_like(f)
            for tap, wt in zip((-1, 0, 1, 2), w):
                lo += wt * bands[0][i + tap]
                hi += wt * bands[1][i + tap]
            g_lo = a[1][k][..., None] + (b[1][k] - a[1][k])[..., None] * u
            g_hi = a[2][k][..., None] + (b[2][k] - a[2][k])[..., None] * u
            on = gain0[k] + (gain1[k] - gain0[k]) * u
            out += on * np.sum(g_lo * lo + g_hi * hi, axis=1)
            if self._tails:
                out += on * self._tail_mix(k, a[3], b[3], u)
        if self._ambient is not None:
            out += self._ambient[:, self.offset + s0 : self.offset + s0 + n]
        if self.mic_noise > 0:
            out += self.rng.normal(0.0, self.mic_noise, size=out.shape)
        # the converter clips at full scale
        return np.clip(out, -1.0, 1.0).astype(np.float32)
