"""Source signals, synthesised locally (no downloads): the ringing clock and the five distractor types of the paper.

The distractors are the ``sim`` family of the one sound library shared with the augmentations
(:mod:`soundact.audio.library`): every generator takes ``(n, fs, rng)`` and returns a float32 mono signal of ``n``
samples, deterministic for a given generator state. Signals are produced once per episode (vectorised numpy) and
then read by the acoustic renderer, so a step costs no synthesis. :func:`synthesise` also takes any other sound of
the library by its qualified name (``aug.chords``). A folder of WAV/FLAC files (ESC-50's layout or any folder of
.wav) can stand in for the synthetic distractors: see :class:`WavLibrary`, which reads with
:func:`soundact.audio.read_audio`.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..audio import library
from ..audio.io import AudioFileError, read_audio
from ..audio.sim_synths import GENERATORS, REFERENCE_RMS, _normalise, alarm, beep, conversation, keyboard, music
from ..audio.sim_synths import KINDS as DISTRACTOR_KINDS
from .errors import SimError

# the generators lived here before the sound library; they stay importable from here
__all__ = [
    "DISTRACTOR_KINDS", "ESC50_CATEGORIES", "FS", "GENERATORS", "REFERENCE_RMS", "ClockSound", "WavLibrary",
    "alarm", "beep", "conversation", "keyboard", "music", "read_wav", "synthesise",
]

FS = 48_000


# -- the target: an electronic alarm clock ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ClockSound:
    """A beeping alarm: groups of ``beeps`` tones of ``freq`` Hz, each ``beep_s`` long, groups every ``period_s``."""

    freq: float = 3000.0
    beeps: int = 4
    beep_s: float = 0.07
    period_s: float = 0.9
    phase_s: float = 0.0  # where in the pattern the episode starts (the alarm began before the robot listened)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> ClockSound:
        beeps = int(rng.integers(3, 5))
        beep_s = float(rng.uniform(0.06, 0.09))
        period = 2 * beeps * beep_s + float(rng.uniform(0.30, 0.50))
        return cls(float(rng.uniform(2600, 3400)), beeps, beep_s, period, float(rng.uniform(0, period)))

    def render(self, n: int, fs: int = FS, rng: np.random.Generator | None = None) -> np.ndarray:
        # the on/off envelope is periodic: build one period (whole samples) and tile it
        period_n = max(1, int(round(self.period_s * fs)))
        tp = np.arange(period_n) / fs
        k = np.floor(tp / (2 * self.beep_s))
        tb = tp - k * 2 * self.beep_s  # time within one on/off cycle
        on = (k < self.beeps) & (tb < self.beep_s)
        # 3 ms ramps: a beep with hard edges would click, which the renderer must not be blamed for
        ramp = np.clip(np.minimum(tb, self.beep_s - tb) / 0.003, 0.0, 1.0)
        one = np.where(on, ramp, 0.0)
        start = int(round(self.phase_s * fs)) % period_n
        env = np.tile(one, -(-(n + start) // period_n))[start : start + n]
        t = np.arange(n) / fs
        s = np.sin(2 * np.pi * self.freq * t)
        s2 = s * s
        # a piezo buzzer's square-ish tone: odd harmonics 1, 1/3, 1/5, 1/7, with sin(kx) from sin(x) by the
        # Chebyshev identities (one transcendental call instead of four)
        s3 = 3 * s - 4 * s * s2
        s5 = s * (5 - 20 * s2 + 16 * s2 * s2)
        s7 = s * (7 - 56 * s2 + 112 * s2 * s2 - 64 * s2 * s2 * s2)
        tone = s + s3 / 3 + s5 / 5 + s7 / 7
        return _normalise(env * tone)


def synthesise(kind: str, n: int, fs: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` samples of distractor ``kind`` (one of :data:`DISTRACTOR_KINDS`, or a qualified library name) at RMS
    :data:`REFERENCE_RMS`."""
    return library.synthesise(kind, n, fs, rng, family="sim", rms=REFERENCE_RMS)


# -- WAV folders -----------------------------------------------------------------------------------------------------
# ESC-50 categories that stand for each of the paper's distractor types (the others fall back to any clip)
ESC50_CATEGORIES = {
    "alarm": ("clock_alarm", "church_bells"),
    "keyboard": ("keyboard_typing", "mouse_click"),
    "beep": ("clock_tick",),
    "conversation": ("laughing", "coughing", "crying_baby", "sneezing"),
}



class WavLibrary:
    """Distractor clips from a folder: ESC-50 (``audio/*.wav`` with ``meta/esc50.csv``) or any folder of ``.wav``.

    Clips are read by :func:`soundact.audio.read_audio` (soundfile: integer PCM of any width or float, to the
    same full scale), mixed to mono and resampled to ``fs`` with torchaudio's sinc resampler, so a 44.1 kHz clip
    is not mixed into 48 kHz audio at the wrong speed; decoded clips are kept in the shared byte-bounded cache.
    """

    def __init__(self, folder: str | Path, fs: int = FS):
        self.folder = Path(folder)
        self.fs = fs
        if not self.folder.is_dir():
            raise FileNotFoundError(f"distractor_dir {str(self.folder)!r} is not a folder")
        audio = self.folder / "audio"
        root = audio if audio.is_dir() else self.folder
        self.files = sorted(p for p in root.rglob("*") if p.suffix.lower() == ".wav" and p.is_file())
        if not self.files:
            raise SimError(f"distractor_dir {str(self.folder)!r} holds no .wav files (looked in {str(root)!r} and below)")
        self.categories: dict[str, str] = {}
        csv_path = self.folder / "meta" / "esc50.csv"
        if csv_path.is_file():
            with open(csv_path, newline="") as fh:
                for row in csv.DictReader(fh):
                    if "filename" not in row or "category" not in row:
                        raise SimError(f"{csv_path}: expected ESC-50 columns 'filename' and 'category', got {list(row)}")
                    self.categories[row["filename"]] = row["category"]

    def candidates(self, kind: str) -> list[Path]:
        wanted = ESC50_CATEGORIES.get(kind, ())
        hits = [p for p in self.files if self.categories.get(p.name) in wanted]
        return hits or self.files

    def load(self, path: Path) -> np.ndarray:
        """The whole clip, mono float32 at ``fs`` (read-only: it is the cached array)."""
        return read_wav(path, self.fs)

    def clip(self, kind: str, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` samples for a distractor of ``kind``: a clip chosen by ``rng``, looped to length."""
        files = self.candidates(kind)
        x = self.load(files[int(rng.integers(0, len(files)))])
        reps = -(-n // len(x))
        start = int(rng.integers(0, len(x)))
        return _normalise(np.tile(x, reps + 1)[start : start + n])


def read_wav(path: str | Path, fs: int = FS) -> np.ndarray:
    """A WAV/FLAC file as float32 mono at ``fs`` (:func:`soundact.audio.read_audio`), refused when it is silent.

    Errors are :class:`soundact.audio.AudioFileError` (a ``ValueError``) naming the file and what is wrong.
    """
    x = read_audio(path, fs, channels="mono")
    if not np.any(x):
        raise AudioFileError(path, "is silent (all samples are zero): it cannot be scaled to a distractor's level")
    return x
