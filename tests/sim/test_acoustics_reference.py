"""The simulator's sound checked against physics, not against itself.

- The room: with the late tail and the wrist shadow off, the renderer is a first-order image-source model of a
  shoebox. pyroomacoustics (an independent, widely used implementation) computes the same room's impulse responses;
  the noise rendered by each must agree in level per microphone (within LEVEL_DB), in level difference (ILD_DB)
  and sample by sample (correlation at least CORRELATION_MIN at the predicted alignment: a one-sample error in any
  path's delay, or a wrong wall, drops it well below). The residual is the two fractional-delay interpolators
  (cubic Lagrange here, an 81-tap windowed sinc there) on noise band-limited to 10 kHz.
- The time difference: in free field, the cross-correlation lag between the microphones equals the path
  difference over the speed of sound (within 0.3 samples, 6 us) at every azimuth, and follows the far-field law
  d sin(theta) / c for a distant source.
- The level over the last 30 cm: with the room's late field on, the level at the microphones follows the
  classical room-acoustics sum of the direct field and the diffuse field (Hopkins-Stryker: 1/r^2 + 16 pi / R, with
  the room constant R = S a / (1 - a)) within NEAR_FIELD_DB. The renderer sets its diffuse energy by Sabine's
  16 pi / (S a), slightly louder than the room constant says; within 30 cm the direct sound is 10 dB above either.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import butter, fftconvolve, lfilter

from soundact.sim import scene
from soundact.sim.acoustics import SPEED_OF_SOUND, Room, Source, StereoRenderer

pra = pytest.importorskip("pyroomacoustics", reason="the reference model (dev extra: pip install -e '.[dev]')")

FS = 48_000
BLOCK = 2400
BLOCKS = 12
TIP = np.array([0.42, 0.0, 0.25])
LEVEL_DB = 0.25
ILD_DB = 0.1
CORRELATION_MIN = 0.99
NEAR_FIELD_DB = 1.0
SOURCE_LEVEL = 0.05  # amplitude at 1 m: quiet enough that 7 cm away the converter does not clip (it does at 1.0)
PRA_DELAY = 40  # pyroomacoustics centres each path's 81-tap fractional-delay filter: every arrival is 40 samples late


def band_limited_noise(n: int, seed: int = 0) -> np.ndarray:
    b, a = butter(6, 10_000 / (FS / 2))
    return (lfilter(b, a, np.random.default_rng(seed).standard_normal(n)) * 0.25).astype(np.float32)


def render(room: Room, position, tip=TIP, **kw) -> tuple[np.ndarray, np.ndarray, StereoRenderer]:
    """The renderer's output at a still tip, from the start block on [2, n], the source signal and the renderer."""
    n = StereoRenderer.required_length(room, FS, BLOCK, BLOCKS)
    x = band_limited_noise(n)
    kw = {"mic_noise": 0.0, "ambient_level": 0.0, "table": None, "shadow": False, **kw}
    r = StereoRenderer([Source(x, np.asarray(position, float), SOURCE_LEVEL, "noise")], room, scene.mic_offsets(),
                       fs=FS, block=BLOCK, n_blocks=BLOCKS, **kw)
    out = [r.start(tip)] + [r.step(tip) for _ in range(BLOCKS)]
    return np.concatenate(out, axis=1).astype(np.float64), x, r


def reference(room: Room, position, x: np.ndarray, renderer: StereoRenderer, tip=TIP) -> np.ndarray:
    """pyroomacoustics' first-order image-source rendering of ``x``, aligned to the renderer's output samples."""
    origin = np.asarray(room.table_origin)
    model = pra.ShoeBox(list(room.size), fs=FS, materials=pra.Material(room.absorption), max_order=1,
                        air_absorption=False)
    model.add_source(np.asarray(position, float) + origin)
    model.add_microphone_array((tip + scene.mic_offsets() + origin).T)
    model.compute_rir()
    n = BLOCK * (BLOCKS + 1)
    out = []
    for m in range(2):
        y = SOURCE_LEVEL * fftconvolve(x.astype(np.float64), np.asarray(model.rir[m][0]))
        # the renderer's output sample j reads the source at pad + j - delay; pyroomacoustics' at n - delay - 40
        start = renderer.pad + PRA_DELAY
        out.append(y[start:start + n])
    return np.stack(out)


def level_db(x: np.ndarray) -> np.ndarray:
    return 10 * np.log10(np.mean(x**2, axis=-1))


@pytest.mark.parametrize("position", [(0.55, 0.35, 0.05), (0.30, -0.45, 0.02), (0.80, 0.10, 0.40)],
                         ids=["left", "right", "ahead-above"])
def test_the_room_agrees_with_an_independent_image_source_model(position):
    room = Room.around_table(absorption=0.35)
    out, x, renderer = render(room, position, reverb=False)
    ref = reference(room, position, x, renderer)
    skip = BLOCK  # the start block holds the onset of the reflections' history for both
    out, ref = out[:, skip:], ref[:, skip:]
    assert np.abs(level_db(out) - level_db(ref)).max() < LEVEL_DB, (level_db(out), level_db(ref))
    ild, ild_ref = np.diff(level_db(out))[0], np.diff(level_db(ref))[0]
    assert abs(ild - ild_ref) < ILD_DB, (ild, ild_ref)
    for m in range(2):
        assert np.corrcoef(out[m], ref[m])[0, 1] >= CORRELATION_MIN


def test_the_comparison_catches_a_misplaced_wall():
    # the same check against a room 20 cm shorter in y: one wall's reflection arrives early, the waveforms part
    position = (0.55, 0.35, 0.05)
    room = Room.around_table(absorption=0.35)
    out, x, renderer = render(room, position, reverb=False)
    wrong = Room(size=(6.0, 4.8, 3.0), table_origin=room.table_origin, absorption=0.35)
    ref = reference(wrong, position, x, renderer)
    assert min(np.corrcoef(out[m, BLOCK:], ref[m, BLOCK:])[0, 1] for m in range(2)) < CORRELATION_MIN


def lag_samples(x: np.ndarray) -> float:
    """How many samples the right channel lags the left (cross-correlation peak, parabolic interpolation)."""
    xc = fftconvolve(x[1], x[0][::-1])
    k = int(np.argmax(xc))
    a, b, c = xc[k - 1], xc[k], xc[k + 1]
    return k - (len(x[0]) - 1) + 0.5 * (a - c) / (a - 2 * b + c)


@pytest.mark.parametrize("azimuth", [-75, -40, -15, 0, 20, 50, 80])
def test_the_time_difference_is_the_path_difference_at_every_azimuth(azimuth):
    room = Room.around_table(absorption=1.0)  # free field: the walls absorb everything
    centre = TIP + scene.CAMERA_OFFSET
    a = math.radians(azimuth)
    for distance in (0.3, 2.0):
        position = centre + distance * np.array([math.cos(a), math.sin(a), 0.0])
        if not room.contains(position[None])[0]:
            continue
        out, _, _ = render(room, position, reverb=False)
        mics = TIP + scene.mic_offsets()
        r = np.linalg.norm(mics - position, axis=1)
        exact = (r[1] - r[0]) / SPEED_OF_SOUND * FS
        assert lag_samples(out[:, BLOCK:]) == pytest.approx(exact, abs=0.3)
        if distance == 2.0:  # far field: d sin(theta) / c, to within the wavefront's curvature
            far = scene.MIC_SPACING * math.sin(a) / SPEED_OF_SOUND * FS
            assert exact == pytest.approx(far, abs=0.1 + 0.01 * abs(far))


def hopkins_stryker_db(r: float, room: Room) -> float:
    """Direct plus diffuse level (dB re. the direct sound at 1 m) at distance r: 10 log10(1 / r^2 + 16 pi / R)."""
    a = room.absorption
    room_constant = room.surface * a / (1 - a)
    return 10 * math.log10(1 / r**2 + 16 * math.pi / room_constant)


def test_the_level_over_the_last_30_cm_follows_the_direct_and_diffuse_fields():
    room = Room.around_table(absorption=0.35)
    centre = TIP + scene.CAMERA_OFFSET
    rendered, theory = [], []
    for r in (0.30, 0.20, 0.12, 0.07):
        position = centre + np.array([r, 0.0, 0.0])  # straight ahead: both microphones at the same distance
        out, x, _ = render(room, position, reverb=True, rng=np.random.default_rng(1))
        mic_r = float(np.linalg.norm(TIP + scene.mic_offsets()[0] - position))
        rendered.append(level_db(out[:, BLOCK:]).mean() - level_db(SOURCE_LEVEL * x))  # re. the direct sound at 1 m
        theory.append(hopkins_stryker_db(mic_r, room))
        assert np.abs(out).max() < 0.9  # the converter did not clip
    assert np.abs(np.array(rendered) - np.array(theory)).max() < NEAR_FIELD_DB, (rendered, theory)
    # and the rise from 30 cm to 7 cm is the theory's
    assert rendered[-1] - rendered[0] == pytest.approx(theory[-1] - theory[0], abs=NEAR_FIELD_DB)
