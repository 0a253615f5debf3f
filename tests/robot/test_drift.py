"""Two USB microphones on two clocks: host-time mapping, rate estimate and fractional resampling."""

from __future__ import annotations

import numpy as np
import pytest

from soundact.robot.audio import FakeAudioBackend, FakeAudioDevice, TwoDeviceCapture
from soundact.robot.clock import SimClock
from soundact.robot.drift import ClockModel, StampedStream, fractional_read
from soundact.robot.errors import AudioDeviceError
from soundact.robot.rig import TwoMicsAudio

_rng = np.random.default_rng(0)
FREQS, PHASES, AMPS = _rng.uniform(100, 2000, 8), _rng.uniform(0, 6.28, 8), _rng.uniform(0.02, 0.06, 8)


def heard(t: np.ndarray) -> np.ndarray:
    """The same sound at both mics (a sum of tones: exact at any time)."""
    return (AMPS * np.sin(2 * np.pi * FREQS * t[:, None] + PHASES)).sum(1, keepdims=True)


def capture(drift_ppm: float, seconds: float = 8.0, jitter: float = 2e-5):
    clock = SimClock(50.0)
    backend = FakeAudioBackend([
        FakeAudioDevice("USB Mic L", 1, signal=heard, jitter_s=jitter, seed=1),
        FakeAudioDevice("USB Mic R", 1, signal=heard, drift_ppm=drift_ppm, start_delay=0.013, jitter_s=jitter, seed=2),
    ], clock)
    cfg = TwoMicsAudio(left={"device": "Mic L"}, right={"device": "Mic R"}, drift_window_s=5.0)
    cap = TwoDeviceCapture(cfg, backend=backend, clock=clock.now)
    cap.start()
    out = []
    for _ in range(int(seconds / 0.05)):
        clock.wait(0.05)
        backend.advance()
        out += cap.poll()
    return cap, out


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(a ** 2)))


def test_drifting_mic_is_resampled_onto_the_other_clock():
    cap, blocks = capture(drift_ppm=300.0)
    assert cap.drift_ppm == pytest.approx(300.0, abs=5.0)
    x = np.concatenate([b for _, b in blocks], axis=1)
    tail = x[:, -2 * 48000:]
    assert rel_err(tail[0], tail[1]) < 0.05  # the two channels hear the same sound, sample-aligned
    # consecutive blocks are contiguous on the left clock: their stamps advance by their lengths
    t = np.array([b[0] for b in blocks])
    n = np.array([b[1].shape[1] for b in blocks])
    assert np.allclose(np.diff(t), n[:-1] / 48000, atol=2e-5)


def test_without_the_correction_the_channels_drift_apart():
    # the raw right stream, paired with the left by sample index, is hundreds of ppm off: after 8 s the pair is
    # ~110 samples apart, which the correction above removes
    fs = 48000
    t_left = 50 + np.arange(8 * fs) / fs
    t_right = 50.013 + np.arange(8 * fs) / (fs * (1 + 300e-6))
    raw_l, raw_r = heard(t_left)[:, 0], heard(t_right)[:, 0]
    assert rel_err(raw_l[-2 * fs:], raw_r[-2 * fs:]) > 0.5


def test_fractional_read_is_exact_on_the_grid_and_accurate_between():
    fs = 48000
    x = heard(np.arange(4000) / fs).T.astype(np.float32)
    on = fractional_read(x, 100, np.arange(200.0, 300.0))  # global index 100 is column 0
    assert np.allclose(on[0], x[0, 100:200], atol=1e-6)
    pos = np.linspace(500, 3000, 777)
    got = fractional_read(x, 0, pos)[0]
    want = heard(pos / fs)[:, 0]
    assert rel_err(want, got) < 5e-3


def test_clock_model_refuses_a_device_at_another_rate():
    m = ClockModel(48000, min_fit_s=1.0, name="audio.left (Mic)")
    with pytest.raises(AudioDeviceError, match=r"about 44100 samples/s.*rig says 48000 Hz"):
        for b in range(400):
            m.add(b * 441, 10 + b * 0.01)  # really 44.1 kHz


def test_a_dropout_is_filled_with_silence_and_a_long_one_refused():
    s = StampedStream(1, 1000, max_gap=0.1)
    for k in range(5):
        s.add(k * 0.01, np.ones((1, 10)))
    s.add(0.05 + 0.03, np.ones((1, 10)))  # 30 samples lost
    assert s.end == 50 + 30 + 10 and s.gaps == 1
    assert np.all(s.read(50, 80) == 0) and np.all(s.read(80, 90) == 1)
    with pytest.raises(AudioDeviceError, match=r"0.500 s of audio missing"):
        s.add(0.09 + 0.5, np.ones((1, 10)))
