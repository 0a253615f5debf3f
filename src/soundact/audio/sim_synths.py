"""The simulator's distractor family (``sim.*`` in :mod:`soundact.audio.library`): numpy synthesisers.

Every generator takes ``(n, fs, rng)`` with a ``numpy.random.Generator`` and returns a float32 mono signal of ``n``
samples at RMS :data:`REFERENCE_RMS`, deterministic for a given generator state. The code is the simulator's, moved
here unchanged so that its sounds (and so the demo's result) stay bit-identical for the same seeds.
"""

from __future__ import annotations

import numpy as np
from scipy import signal as sps

#: the simulator's kinds, in the order its scenarios draw them
KINDS = ("music", "conversation", "keyboard", "alarm", "beep")
# every signal is scaled to this RMS before the scenario's level is applied, so levels compare like with like
REFERENCE_RMS = 0.25


def _normalise(x: np.ndarray) -> np.ndarray:
    rms = float(np.sqrt(np.mean(x.astype(np.float64) ** 2)))
    return (x * (REFERENCE_RMS / rms) if rms > 0 else x).astype(np.float32)


def _envelope(t: np.ndarray, attack: float, decay: float) -> np.ndarray:
    """Attack ramp then exponential decay; t is time since the onset (negative = silence)."""
    env = np.where(t < attack, np.clip(t / attack, 0.0, 1.0), np.exp(-(t - attack) / decay))
    return np.where(t < 0, 0.0, env)


def _at_low_rate(gen):
    """Synthesise band-limited material at a third of the rate, then resample: 3x less work for the same sound."""

    def wrapped(n: int, fs: int, rng: np.random.Generator) -> np.ndarray:
        low = gen(-(-n // 3) + 8, fs // 3, rng)
        return _normalise(sps.resample_poly(low, 3, 1)[:n])

    wrapped.__doc__ = gen.__doc__
    wrapped.__name__ = gen.__name__
    return wrapped


@_at_low_rate
def music(n: int, fs: int, rng: np.random.Generator) -> np.ndarray:
    """Classical-music-like: a diatonic chord progression with a melody, string-ish additive tones with vibrato."""
    t = np.arange(n) / fs
    out = np.zeros(n)
    root = 196.0 * 2 ** (int(rng.integers(0, 12)) / 12)
    scale = np.array([0, 2, 4, 5, 7, 9, 11, 12, 14, 16])
    chords = [(0, 2, 4), (3, 5, 7), (4, 6, 8), (0, 2, 4), (5, 7, 9), (1, 3, 5), (4, 6, 8)]
    beat = float(rng.uniform(0.35, 0.55))
    partials = np.arange(1, 7)
    amps = 1.0 / partials**1.3

    def note(f0: float, start: float, dur: float, gain: float) -> None:
        i0, i1 = int(start * fs), min(n, int((start + dur + 0.3) * fs))
        if i0 >= n:
            return
        tt = t[i0:i1] - start
        vib = 1 + 0.004 * np.sin(2 * np.pi * 5.5 * tt)
        env = _envelope(tt, 0.04, dur * 0.6) * (tt < dur + 0.3)
        ph = 2 * np.pi * f0 * np.cumsum(vib) / fs
        out[i0:i1] += gain * env * (np.sin(np.outer(ph, partials)) @ amps)

    start, c = 0.0, int(rng.integers(0, len(chords)))
    while start < t[-1]:
        chord = chords[c % len(chords)]
        for deg in chord:
            note(root * 2 ** (scale[deg] / 12), start, 4 * beat, 0.25)
        for b in range(4):  # melody: one note per beat, an octave up
            deg = int(rng.choice(scale[:8]))
            note(root * 2 * 2 ** (deg / 12), start + b * beat, beat * float(rng.uniform(0.6, 1.0)), 0.35)
        start += 4 * beat
        c += int(rng.integers(1, 3))
    return _normalise(out)


_VOWELS = np.array(  # formants F1, F2, F3 (Hz) of a few vowels
    [[730, 1090, 2440], [270, 2290, 3010], [300, 870, 2240], [530, 1840, 2480], [570, 840, 2410], [660, 1720, 2410]]
)


def _resonator(x: np.ndarray, f: float, bw: float, fs: int) -> np.ndarray:
    r = np.exp(-np.pi * bw / fs)
    a = [1.0, -2 * r * np.cos(2 * np.pi * f / fs), r * r]
    return sps.lfilter([1 - r], a, x)


@_at_low_rate
def conversation(n: int, fs: int, rng: np.random.Generator) -> np.ndarray:
    """Conversation-like babble: two formant-synthesised voices taking turns, syllables with intonation and pauses."""
    out = np.zeros(n)
    for voice, f0_base in enumerate((float(rng.uniform(100, 140)), float(rng.uniform(190, 240)))):
        pos = int(rng.uniform(0.0, 0.8) * fs) + voice * int(1.2 * fs)
        while pos < n:
            # a phrase of syllables, then the other voice's turn
            for _ in range(int(rng.integers(3, 9))):
                dur = int(rng.uniform(0.12, 0.28) * fs)
                seg = min(dur, n - pos)
                if seg <= 0:
                    break
                tt = np.arange(seg) / fs
                f0 = f0_base * (1 + 0.15 * np.sin(np.pi * tt / (dur / fs)) * rng.uniform(-1, 1))
                ph = np.cumsum(f0) / fs
                src = (np.diff(np.floor(ph), prepend=0.0) > 0).astype(float)  # glottal pulses
                src += 0.05 * rng.standard_normal(seg)  # breath
                formants = _VOWELS[int(rng.integers(0, len(_VOWELS)))]
                y = sum(_resonator(src, float(f), 80.0 + 0.05 * float(f), fs) * g for f, g in zip(formants, (1, 0.6, 0.3)))
                out[pos : pos + seg] += y * np.hanning(seg)
                pos += dur + int(rng.uniform(0.0, 0.06) * fs)
            pos += int(rng.uniform(1.0, 2.2) * fs)
    return _normalise(out)


def keyboard(n: int, fs: int, rng: np.random.Generator) -> np.ndarray:
    """Keyboard typing: bursts of short broadband clicks (key down and up) with a lower thud for the space bar."""
    out = np.zeros(n)
    click_len = int(0.012 * fs)
    tt = np.arange(click_len) / fs
    b, a = sps.butter(2, [1500 / (fs / 2), 9000 / (fs / 2)], btype="band")
    t = float(rng.uniform(0, 0.3))
    k = 0
    while t < n / fs:
        i = int(t * fs)
        space = k % int(rng.integers(4, 8)) == 0
        noise = sps.lfilter(b, a, rng.standard_normal(click_len))
        click = noise * np.exp(-tt / (0.0025 if not space else 0.004))
        if space:
            click += 0.8 * np.sin(2 * np.pi * 180 * tt) * np.exp(-tt / 0.006)
        for j, g in ((i, 1.0), (i + int(rng.uniform(0.06, 0.1) * fs), 0.5)):  # press, then release
            if j < n:
                m = min(click_len, n - j)
                out[j : j + m] += g * click[:m]
        k += 1
        t += float(rng.exponential(0.14)) + 0.05
        if rng.random() < 0.08:  # a pause between words or lines
            t += float(rng.uniform(0.4, 1.2))
    return _normalise(out)


def alarm(n: int, fs: int, rng: np.random.Generator) -> np.ndarray:
    """Another alarm clock, mechanical: a hammer striking two bells ~20 times a second, ringing in bursts."""
    t = np.arange(n) / fs
    f = float(rng.uniform(1800, 2600))
    partials = np.array([1.0, 2.32, 4.25])
    strike_hz = float(rng.uniform(16, 22))
    ts = np.mod(t, 1 / strike_hz)
    ring = np.exp(-ts / 0.02)
    tone = np.sin(2 * np.pi * np.outer(t, f * partials)) @ np.array([1.0, 0.5, 0.25])
    on_s, off_s = float(rng.uniform(1.5, 3.0)), float(rng.uniform(0.5, 1.2))
    tb = np.mod(t + float(rng.uniform(0, on_s + off_s)), on_s + off_s)
    gate = np.clip(np.minimum(tb, on_s - tb) / 0.01, 0, 1) * (tb < on_s)
    return _normalise(tone * ring * gate)


def beep(n: int, fs: int, rng: np.random.Generator) -> np.ndarray:
    """A similar beep (a microwave or a phone): pure-tone beeps in pairs near the clock's pitch, the hardest distractor."""
    t = np.arange(n) / fs
    f = float(rng.uniform(2200, 3800))
    beep_s = float(rng.uniform(0.08, 0.15))
    period = float(rng.uniform(0.8, 1.4))
    tp = np.mod(t + float(rng.uniform(0, period)), period)
    env = np.zeros(n)
    for k in range(2):
        tb = tp - k * 2 * beep_s
        env += np.clip(np.minimum(tb, beep_s - tb) / 0.003, 0, 1) * (tb >= 0) * (tb < beep_s)
    return _normalise(env * np.sin(2 * np.pi * f * t))


#: name -> generator, in KINDS order
GENERATORS = {"music": music, "conversation": conversation, "keyboard": keyboard, "alarm": alarm, "beep": beep}
