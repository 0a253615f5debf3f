"""Pins: every synthesiser and every WAV-folder draw gives the samples it gave before the audio IO was unified.

``audio_pins.json`` was written by ``python tests/audio/test_audio_pins.py --write`` from the code *before*
the refactor (sim/sounds.py and augment/noise_sources.py with their own readers and synthesisers), so these
tests say the simulator's sounds (hence the demo's result) and the augmentations' draws did not move.

Each output is pinned by a fingerprint (its size, sums and a few samples) compared with a tolerance, never by
its bits: libm and SIMD paths round the last bit differently from one CPU vendor or instruction set to another
(the pins were written on an Intel CPU with AVX-512; an AMD CPU with AVX-512 rounds some chords differently), and
a key of "machine + SIMD level" cannot tell such CPUs apart. The tolerance still catches any real change of a sound.
"""

from __future__ import annotations

import json
import sys
import wave
from pathlib import Path

import numpy as np
import pytest

PINS = Path(__file__).with_name("audio_pins.json")
SIM_SEEDS = (0, 7)
AUG_SEEDS = (0, 11)


def _wav_folder(root: Path) -> Path:
    """A small folder of every WAV flavour the readers handle, written by scipy (the test's own bytes)."""
    from scipy.io import wavfile

    rng = np.random.default_rng(1234)
    root.mkdir(parents=True, exist_ok=True)

    def ints(n, ch, bits):
        top = 2 ** (bits - 1)
        return rng.integers(-top // 3, top // 3, size=(n, ch) if ch > 1 else n)

    wavfile.write(root / "a_int16_mono_44k1.wav", 44100, ints(4410, 1, 16).astype(np.int16))
    wavfile.write(root / "b_int16_stereo_16k.wav", 16000, ints(1600, 2, 16).astype(np.int16))
    wavfile.write(root / "c_int32_mono_48k.wav", 48000, (ints(2400, 1, 32)).astype(np.int32))
    wavfile.write(root / "d_uint8_mono_8k.wav", 8000, rng.integers(40, 216, 800).astype(np.uint8))
    wavfile.write(root / "e_float_stereo_22k05.wav", 22050, (0.3 * rng.standard_normal((2205, 2))).astype(np.float32))
    with wave.open(str(root / "f_int24_stereo_32k.wav"), "wb") as w:  # scipy cannot write 24-bit
        w.setnchannels(2)
        w.setsampwidth(3)
        w.setframerate(32000)
        w.writeframes(b"".join(int(v).to_bytes(4, "little", signed=True)[:3] for v in ints(1600, 2, 24).reshape(-1)))
    return root


def _sim_float_folder(root: Path) -> Path:
    """WAVs the simulator reads without resampling or integer scaling (48 kHz float): its draws must not move."""
    from scipy.io import wavfile

    rng = np.random.default_rng(99)
    root.mkdir(parents=True, exist_ok=True)
    wavfile.write(root / "mono.wav", 48000, (0.2 * rng.standard_normal(9600)).astype(np.float32))
    wavfile.write(root / "stereo.wav", 48000, (0.2 * rng.standard_normal((7200, 2))).astype(np.float32))
    return root


def compute(tmp: Path) -> dict[str, np.ndarray]:
    """Every pinned output, through the public API only (so the same function runs on old and new code)."""
    import torch

    from soundact.augment.noise_sources import SYNTH_KINDS, FolderNoise, SynthNoise
    from soundact.sim import sounds

    out: dict[str, np.ndarray] = {}
    for kind in sounds.DISTRACTOR_KINDS:
        for seed in SIM_SEEDS:
            out[f"sim/{kind}/48000/{seed}"] = sounds.synthesise(kind, 48000, 48000, np.random.default_rng(seed))
        out[f"sim/{kind}/24000/3"] = sounds.synthesise(kind, 9000, 24000, np.random.default_rng(3))
    for seed in SIM_SEEDS:
        rng = np.random.default_rng(seed)
        out[f"sim/clock/{seed}"] = sounds.ClockSound.sample(rng).render(30000)

    g = lambda s: torch.Generator().manual_seed(s)  # noqa: E731
    for rate in (16000, 48000):
        src = SynthNoise(rate)
        for kind in SYNTH_KINDS:
            for seed in AUG_SEEDS:
                out[f"aug/{kind}/{rate}/{seed}"] = src.synthesise(kind, rate // 2, g(seed)).numpy()
    out["aug/bank"] = SynthNoise(16000, bank=6, bank_seconds=0.5).sample_batch(5, 3000, g(5)).numpy()
    out["aug/fresh"] = SynthNoise(16000, ["tone", "beep", "clicks"]).sample_batch(3, 2000, g(6)).numpy()

    folder = _wav_folder(tmp / "wavs")
    for normalize in ("rms", "peak", "none"):
        for rate in (16000, 48000):
            src = FolderNoise(folder, rate, normalize=normalize)
            out[f"folder/{normalize}/{rate}"] = src.sample_batch(8, 3000, g(rate + len(normalize))).numpy()
    out["folder/clip2/16000"] = FolderNoise(folder, 16000).clip(2).numpy()

    lib = sounds.WavLibrary(_sim_float_folder(tmp / "sim_wavs"))
    for seed in SIM_SEEDS:
        out[f"wavlib/float48k/{seed}"] = lib.clip("music", 20000, np.random.default_rng(seed))
    return {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in out.items()}


def fingerprint(x: np.ndarray) -> list[float]:
    flat = x.astype(np.float64).reshape(-1)
    picks = flat[np.linspace(0, flat.size - 1, 8).astype(int)] if flat.size else np.zeros(0)
    return [float(flat.size), float(flat.sum()), float(np.abs(flat).sum()), float((flat**2).sum()), *map(float, picks)]


@pytest.fixture(scope="module")
def current(tmp_path_factory):
    return compute(tmp_path_factory.mktemp("pins"))


@pytest.fixture(scope="module")
def pins():
    return json.loads(PINS.read_text())


def test_the_pin_file_covers_every_output(current, pins):
    assert sorted(current) == sorted(pins["outputs"])


@pytest.mark.parametrize("key", sorted(json.loads(PINS.read_text())["outputs"]) if PINS.is_file() else ["<no pins>"])
def test_output_is_unchanged(current, pins, key):
    want = pins["outputs"][key]
    x = current[key]
    np.testing.assert_allclose(fingerprint(x), want["fingerprint"], rtol=1e-5, atol=1e-4, err_msg=key)


if __name__ == "__main__":  # regenerate (only from code whose outputs are known good)
    import tempfile

    import torch

    torch.set_num_threads(1)  # as the tests run (conftest.py)
    if "--write" not in sys.argv:
        sys.exit("usage: python tests/audio/test_audio_pins.py --write")
    with tempfile.TemporaryDirectory() as d:
        outs = compute(Path(d))
    PINS.write_text(
        json.dumps({"outputs": {k: {"fingerprint": fingerprint(v)} for k, v in sorted(outs.items())}}, indent=1)
        + "\n"
    )
    print(f"wrote {len(outs)} pins to {PINS}")
