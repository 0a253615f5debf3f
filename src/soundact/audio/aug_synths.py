"""The augmentations' distractor family (``aug.*`` in :mod:`soundact.audio.library`): torch synthesisers.

Every generator takes ``(n, sr, g)`` with a CPU ``torch.Generator`` (or None for torch's global one) and returns
a float64 tensor of ``n`` samples, not yet at any level (``_scale_to_rms`` does that); every partial stays
below 0.45 x ``sr``. The code is the noise bank's, moved here unchanged so that the augmentations' draws stay
bit-identical for the same generator states.
"""

from __future__ import annotations

import math

import torch

#: every clip the augmentations mix in is scaled to this RMS (-20 dBFS) unless told otherwise, so that a gain
#: of 1 means the same loudness whatever the source
TARGET_RMS = 0.1

#: the augmentations' kinds
KINDS: tuple[str, ...] = ("tone", "beep", "babble", "clicks", "chords")


def _randint(high: int, generator: torch.Generator | None) -> int:
    return int(torch.randint(high, (1,), generator=generator).item())


def _uniform(lo: float, hi: float, generator: torch.Generator | None) -> float:
    return lo + (hi - lo) * float(torch.rand((), generator=generator, dtype=torch.float64))


def _log_uniform(lo: float, hi: float, generator: torch.Generator | None) -> float:
    return math.exp(_uniform(math.log(lo), math.log(hi), generator))


def _scale_to_rms(x: torch.Tensor, rms: float = TARGET_RMS) -> torch.Tensor:
    current = x.pow(2).mean().sqrt()
    return x * (rms / current) if current > 1e-8 else x  # a silent clip stays silent


def _nyquist_cap(sr: int, hz: float) -> float:
    return min(hz, 0.45 * sr)  # keep every partial below Nyquist: no aliasing


def _raised_cosine_gate(t: torch.Tensor, on: torch.Tensor, ramp: float) -> torch.Tensor:
    """1 inside [0, on], 0 outside, with ``ramp``-second cosine edges (no clicks at the edges)."""
    edge = torch.minimum(t, on - t).clamp(min=0.0) / ramp
    return torch.where(t < on, 0.5 - 0.5 * torch.cos(math.pi * edge.clamp(max=1.0)), torch.zeros_like(t))


def _synth_tone(n: int, sr: int, g: torch.Generator | None) -> torch.Tensor:
    """A steady tone with a few harmonics, slight vibrato and slow level drift (a hum, a whistle, a fan)."""
    t = torch.arange(n, dtype=torch.float64) / sr
    f0 = _log_uniform(120.0, _nyquist_cap(sr, 3000.0), g)
    vib = 1.0 + _uniform(0.0, 0.01, g) * torch.sin(2 * math.pi * _uniform(3.0, 6.0, g) * t)
    phase = 2 * math.pi * torch.cumsum(f0 * vib, 0) / sr + _uniform(0, 2 * math.pi, g)
    out = torch.zeros(n, dtype=torch.float64)
    for k in range(1, 1 + 1 + _randint(4, g)):
        if k * f0 < 0.45 * sr:
            out += torch.sin(k * phase) / k
    drift = 1.0 + 0.3 * torch.sin(2 * math.pi * _uniform(0.1, 0.5, g) * t + _uniform(0, 2 * math.pi, g))
    return out * drift


def _synth_beep(n: int, sr: int, g: torch.Generator | None) -> torch.Tensor:
    """Groups of 1-4 tone bursts with a pause between groups: an alarm clock, a microwave, a reversing truck."""
    t = torch.arange(n, dtype=torch.float64) / sr
    f = _log_uniform(600.0, _nyquist_cap(sr, 4000.0), g)
    on, off = _uniform(0.04, 0.25, g), _uniform(0.04, 0.3, g)
    per_group, pause = 1 + _randint(4, g), _uniform(0.0, 0.6, g)
    period = per_group * (on + off) + pause
    p = torch.remainder(t + _uniform(0.0, period, g), period)
    idx = torch.floor(p / (on + off))
    within = p - idx * (on + off)
    gate = _raised_cosine_gate(within, torch.full_like(within, on), 0.005) * (idx < per_group)
    carrier = torch.sin(2 * math.pi * f * t)
    if _uniform(0, 1, g) < 0.5:  # many alarms are two-tone
        carrier = carrier + 0.5 * torch.sin(2 * math.pi * _nyquist_cap(sr, f * _uniform(1.2, 1.6, g)) * t)
    return carrier * gate


def _gaussian_bands(freqs: torch.Tensor, centres: torch.Tensor, widths: torch.Tensor) -> torch.Tensor:
    """Sum of Gaussian resonances: ``centres``/``widths`` [frames, k] -> gains [frames, bins]; each weaker than the last."""
    weights = 0.5 ** torch.arange(centres.shape[1], dtype=torch.float64)
    z = (freqs[None, None, :] - centres[:, :, None]) / widths[:, :, None]
    return (weights[None, :, None] * torch.exp(-0.5 * z**2)).sum(dim=1)


def _one_talker(n: int, sr: int, g: torch.Generator | None) -> torch.Tensor:
    """One voice: syllables of 0.12-0.3 s (3-8 a second), each voiced (a glottal pulse train through three
    formants) or unvoiced (noise through one high band), under a sin^2 envelope; some are pauses.

    Vectorised over syllables: the excitation is made for the whole clip and filtered in one STFT whose
    per-frame gains follow the syllable at the frame's centre.
    """
    k = int(n / (0.12 * sr)) + 3  # enough syllables to cover the clip at the fastest rate
    u = lambda lo, hi, size=k: lo + (hi - lo) * torch.rand(size, generator=g, dtype=torch.float64)  # noqa: E731
    dur = u(0.12, 0.30)
    starts = torch.cumsum(dur, 0) - dur - u(0.0, 0.3, 1)  # start mid-syllable
    voiced = torch.rand(k, generator=g) < 0.8
    pause = torch.rand(k, generator=g) < 0.12
    glide = u(-0.15, 0.15)
    f0 = float(u(90.0, 250.0, 1))
    formants = torch.stack(
        [u(300, 850), u(850, _nyquist_cap(sr, 2400)), u(_nyquist_cap(sr, 2400), _nyquist_cap(sr, 3400))], 1
    )
    hiss = u(_nyquist_cap(sr, 2500), _nyquist_cap(sr, 6000))[:, None]

    t = torch.arange(n, dtype=torch.float64) / sr
    syl = (torch.searchsorted(starts, t, right=True) - 1).clamp(0, k - 1)
    frac = ((t - starts[syl]) / dur[syl]).clamp(0.0, 1.0)
    pitch = f0 * (1.0 + glide[syl] * frac)
    cycles = torch.cumsum(pitch, 0) / sr
    pulses = torch.diff(torch.floor(cycles), prepend=torch.floor(cycles[:1])) * (sr / f0) ** 0.5  # ~unit power
    # float32 draws are several times cheaper than float64 ones; the precision is irrelevant for noise
    noise = torch.randn(n, generator=g).double()
    excitation = torch.where(voiced[syl], pulses + 0.05 * noise, noise)

    n_fft = 512 if sr >= 8000 else 128
    hop = n_fft // 4
    window = torch.hann_window(n_fft, dtype=torch.float64)
    freqs = torch.fft.rfftfreq(n_fft, 1.0 / sr).to(torch.float64)
    pad = max(0, n_fft - n)
    spec = torch.stft(torch.nn.functional.pad(excitation, (0, pad)), n_fft, hop, window=window, return_complex=True)
    frame_syl = syl[(torch.arange(spec.shape[1]) * hop).clamp(max=n - 1)]
    widths = torch.tensor([80.0, 120.0, 180.0], dtype=torch.float64).expand(k, 3)
    vowel = _gaussian_bands(freqs, formants, widths)
    fricative = 0.3 * _gaussian_bands(freqs, hiss, torch.full_like(hiss, 900.0))
    # one filter per frame, from the syllable at its centre; syllable edges are silent (the
    # envelope below), so switching filters between frames makes no audible step
    gains = torch.where(voiced[:, None], vowel, fricative)[frame_syl]
    out = torch.istft(spec * gains.T, n_fft, hop, window=window, length=n + pad)[:n]
    envelope = torch.sin(math.pi * frac) ** 2 * (~pause[syl])
    return out * envelope


def _synth_babble(n: int, sr: int, g: torch.Generator | None) -> torch.Tensor:
    """Speech-like sound: formant-filtered pulse trains and noise, modulated at the syllable rate.

    One talker is a conversation; two to four at once are babble.
    """
    talkers = 1 + _randint(4, g)
    out = torch.zeros(n, dtype=torch.float64)
    for _ in range(talkers):
        out += _scale_to_rms(_one_talker(n, sr, g), 1.0) * _uniform(0.5, 1.0, g)
    return out


def _synth_clicks(n: int, sr: int, g: torch.Generator | None) -> torch.Tensor:
    """Keyboard typing: short decaying noise bursts plus a key resonance, key-down and key-up."""
    out = torch.zeros(n, dtype=torch.float64)
    rate = _uniform(4.0, 12.0, g)  # keys a second
    resonance = _uniform(_nyquist_cap(sr, 1500.0), _nyquist_cap(sr, 5000.0), g)
    pos = -_exp_interval(rate, sr, g)
    while pos < n:
        for release, amp in ((False, _uniform(0.4, 1.0, g)), (True, _uniform(0.1, 0.4, g))):
            at = pos + (int(_uniform(0.04, 0.1, g) * sr) if release else 0)
            length = max(4, int(_uniform(0.003, 0.012, g) * sr))
            tt = torch.arange(length, dtype=torch.float64) / sr
            decay = torch.exp(-tt / _uniform(0.0005, 0.002, g))
            burst = torch.randn(length, generator=g, dtype=torch.float64) + torch.sin(2 * math.pi * resonance * tt)
            lo, hi = max(at, 0), min(at + length, n)
            if hi > lo:
                out[lo:hi] += amp * (burst * decay)[lo - at : hi - at]
        pos += _exp_interval(rate, sr, g) + (int(_uniform(0.3, 1.0, g) * sr) if _uniform(0, 1, g) < 0.08 else 0)
    return out


def _exp_interval(rate: float, sr: int, g: torch.Generator | None) -> int:
    # Poisson key presses, never closer than 30 ms (nobody types faster)
    u = max(1e-12, 1.0 - _uniform(0, 1, g))
    return int((0.03 + (-math.log(u)) / rate) * sr)


_CHORDS = ((0, 4, 7), (0, 3, 7), (0, 4, 7, 10), (0, 3, 7, 10), (0, 4, 7, 11))
_PROGRESSION_DEGREES = (0, 2, 4, 5, 7, 9)  # roots from the major scale


def _synth_chords(n: int, sr: int, g: torch.Generator | None) -> torch.Tensor:
    """Music-like sound: a progression of chords of plucked harmonic notes over a bass note."""
    out = torch.zeros(n, dtype=torch.float64)
    key = 45 + _randint(15, g)  # MIDI A2..B3
    pos = -_randint(int(0.5 * sr), g)
    while pos < n:
        dur = _uniform(0.3, 1.0, g)
        length = int((dur + 0.08) * sr)
        tt = torch.arange(length, dtype=torch.float64) / sr
        root = key + _PROGRESSION_DEGREES[_randint(len(_PROGRESSION_DEGREES), g)]
        notes = [root - 12] + [root + 12 + i for i in _CHORDS[_randint(len(_CHORDS), g)]]
        env = (tt / 0.01).clamp(max=1.0) * torch.exp(-tt / _uniform(0.3, 1.0, g))  # 10 ms attack, then decay
        env = env * (1.0 - ((tt - dur) / 0.08).clamp(0.0, 1.0))  # 80 ms release into the next chord
        f = 440.0 * 2 ** ((torch.tensor(notes, dtype=torch.float64) - 69) / 12)
        ph = 2 * math.pi * torch.rand(len(notes), generator=g, dtype=torch.float64)
        k = torch.arange(1, 7, dtype=torch.float64)
        partials = (f[:, None] * k[None, :]).flatten()  # [notes * 6]
        amps = ((1.0 / k**1.5)[None, :] * torch.ones(len(notes), 1, dtype=torch.float64)).flatten()
        amps = amps * (partials < 0.45 * sr)  # nothing at or above Nyquist
        phases = (ph[:, None] * k[None, :]).flatten()
        # float32 is plenty for a distractor's phase and several times faster than float64 here
        arg = (2 * math.pi * partials.float())[:, None] * tt.float()[None, :] + phases.float()[:, None]
        seg = (amps.float()[:, None] * torch.sin(arg)).sum(0).double()
        seg = seg * env
        lo, hi = max(pos, 0), min(pos + length, n)
        if hi > lo:
            out[lo:hi] += seg[lo - pos : hi - pos]
        pos += int(dur * sr)
    return out


#: name -> generator, in KINDS order
GENERATORS = {
    "tone": _synth_tone,
    "beep": _synth_beep,
    "babble": _synth_babble,
    "clicks": _synth_clicks,
    "chords": _synth_chords,
}

