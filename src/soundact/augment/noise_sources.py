"""Where distractor noise clips come from: a folder of WAV files, or synthesised locally.

A :class:`NoiseSource` returns mono clips at the sample rate it was built for, of any requested length.
Both kinds are deterministic under a ``torch.Generator`` (a CPU one: clips are read or made on the CPU).

- :class:`FolderNoise`: ESC-50's layout (``audio/*.wav`` with ``meta/esc50.csv``) or any folder searched
  recursively for ``.wav`` files, read by :func:`soundact.audio.read_audio` (the reader the simulator uses too).
  Files at another rate are resampled (ManiWAV mixed 44.1 kHz clips into 48 kHz audio as if they were
  48 kHz, which shifts every frequency by 9 %), multichannel files are averaged to mono, and a clip is
  randomly cropped, or looped when it is shorter than the request.
- :class:`SynthNoise`: tones, beeps, babble, keyboard clicks and music-like chords, made here so the library
  needs no download: the ``aug`` family of the sound library shared with the simulator
  (:mod:`soundact.audio.library`), which also holds the simulator's kinds (``sim.music``, ...).

:class:`NoiseSourceParams` is the pydantic model the audio augmentations embed as their ``noise`` field.
"""

from __future__ import annotations

import csv
import difflib
import warnings
import weakref
from abc import ABC, abstractmethod
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from ..audio import library
from ..audio.aug_synths import KINDS as SYNTH_KINDS
from ..audio.aug_synths import TARGET_RMS, _randint
from ..audio.io import AudioCache, AudioFileError, audio_info, read_audio
from ..errors import SoundactError


class NoiseSourceError(SoundactError, ValueError):
    """A noise source that cannot be built (its folder, its csv, its categories)."""


class NoiseFolderNotFoundError(NoiseSourceError, FileNotFoundError):
    """The noise folder does not exist."""


#: a file that cannot be read is a :class:`soundact.audio.AudioFileError`; the old name stays importable
WavFormatError = AudioFileError


def read_wav(path: str | Path) -> tuple[np.ndarray, int]:
    """A WAV file as float32 ``[frames, channels]`` in [-1, 1] and its sample rate (:func:`soundact.audio.read_audio`)."""
    rate = audio_info(path).sample_rate
    return np.array(read_audio(path, None, channels="keep", cache=None)), rate


# -- sources -------------------------------------------------------------------------------------
def _check_generator(generator: torch.Generator | None) -> None:
    if generator is not None and generator.device.type != "cpu":
        raise ValueError(f"noise clips are drawn on the CPU: pass a CPU torch.Generator (got one on {generator.device})")


def crop_or_loop(clip: torch.Tensor, num_samples: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """``num_samples`` of a 1-D clip from a random start; a short clip is repeated end to end."""
    n = clip.shape[-1]
    if n == 0:
        raise ValueError("cannot take samples from an empty clip")
    if n >= num_samples:
        start = _randint(n - num_samples + 1, generator)
        return clip[start : start + num_samples]
    start = _randint(n, generator)  # a random phase of the loop, so the seam is not always at 0
    reps = (start + num_samples + n - 1) // n
    return clip.repeat(reps)[start : start + num_samples]


class NoiseSource(ABC):
    """Mono clips at ``sample_rate``."""

    sample_rate: int

    @abstractmethod
    def sample(self, num_samples: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """One clip: a float32 CPU tensor ``[num_samples]``."""

    def sample_batch(self, batch: int, num_samples: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``batch`` independent clips ``[batch, num_samples]``."""
        _check_generator(generator)
        if batch == 0:
            return torch.zeros(0, num_samples)
        return torch.stack([self.sample(num_samples, generator) for _ in range(batch)])

    def warm_up(self) -> int:
        """Make now what the source would otherwise make on first use; returns how many clips that was. For
        benchmarks, whose few timed steps would otherwise pay for it (training pays it over its first steps)."""
        return 0


class FolderNoise(NoiseSource):
    """Clips from a folder of WAV files, at ``sample_rate``.

    ESC-50's layout (``audio/`` and ``meta/esc50.csv``) is recognised: the csv lists the clips and
    ``categories`` picks some of its classes. Any other folder is searched recursively for ``*.wav``.
    Every file's header is checked when the source is built. Decoded, resampled clips are kept in a
    least-recently-used cache of ``cache_mb`` megabytes.
    """

    def __init__(
        self,
        path: str | Path,
        sample_rate: int,
        *,
        categories: Sequence[str] | None = None,
        normalize: Literal["rms", "peak", "none"] = "rms",
        cache_mb: float = 256.0,
    ):
        if sample_rate < 1:
            raise ValueError(f"sample_rate must be a positive number of Hz, got {sample_rate}")
        if normalize not in ("rms", "peak", "none"):
            raise ValueError(f"normalize must be 'rms', 'peak' or 'none', got {normalize!r}")
        self.root = Path(path).expanduser()
        self.sample_rate = int(sample_rate)
        self.normalize = normalize
        self.cache_bytes = int(cache_mb * 2**20)
        if not self.root.exists():
            raise NoiseFolderNotFoundError(f"noise folder {self.root} does not exist (resolved: {self.root.resolve()})")
        if not self.root.is_dir():
            raise NoiseSourceError(f"noise folder {self.root} is not a folder")
        self.files = self._discover(categories)
        self.infos = [audio_info(f) for f in self.files]  # every header checked now, not mid-training
        self.cache = AudioCache(self.cache_bytes)
        # each clip's normalisation factor, computed once per decoded array (weakly: evicting the array drops it)
        self._scales: dict[int, tuple[weakref.ref, tuple[str, torch.Tensor] | None]] = {}

    def _discover(self, categories: Sequence[str] | None) -> list[Path]:
        meta = self.root / "meta" / "esc50.csv"
        audio = self.root / "audio"
        if meta.is_file() and audio.is_dir():
            with meta.open(newline="", encoding="utf-8") as f:
                rows = list(csv.DictReader(f))
            if rows and "filename" not in rows[0]:
                raise NoiseSourceError(f"{meta}: expected a 'filename' column, got columns {list(rows[0])}")
            if categories:
                known = sorted({r.get("category", "") for r in rows})
                for c in categories:
                    if c not in known:
                        close = difflib.get_close_matches(c, known, n=1)
                        hint = f" Did you mean {close[0]!r}?" if close else ""
                        raise NoiseSourceError(f"{meta}: no clips of category {c!r}.{hint} Categories: {', '.join(known)}")
                rows = [r for r in rows if r.get("category") in set(categories)]
            files = [audio / r["filename"] for r in rows]
            missing = [f.name for f in files if not f.is_file()]
            if missing:
                shown = ", ".join(missing[:5]) + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
                raise NoiseSourceError(f"{meta} lists {len(missing)} file(s) missing from {audio}: {shown}")
        else:
            if categories:
                raise NoiseSourceError(
                    f"categories {list(categories)} need ESC-50's {self.root / 'meta' / 'esc50.csv'} and "
                    f"{self.root / 'audio'}/, which {self.root} does not have"
                )
            files = sorted(p for p in self.root.rglob("*") if p.suffix.lower() == ".wav" and p.is_file())
        if not files:
            raise NoiseSourceError(f"noise folder {self.root} holds no .wav files (searched recursively)")
        return files

    def __len__(self) -> int:
        return len(self.files)

    def _raw(self, index: int) -> tuple[np.ndarray, torch.Tensor]:
        arr = read_audio(self.files[index], self.sample_rate, channels="mono", cache=self.cache)
        with warnings.catch_warnings():
            # the cached array is read-only; every path below copies before anything could write
            warnings.simplefilter("ignore", UserWarning)
            return arr, torch.from_numpy(arr)

    def _scale(self, index: int, arr: np.ndarray, clip: torch.Tensor) -> tuple[str, torch.Tensor] | None:
        if self.normalize == "none":
            return None
        known = self._scales.get(index)
        if known is not None and known[0]() is arr:
            return known[1]
        scale: tuple[str, torch.Tensor] | None
        if self.normalize == "rms":
            current = clip.pow(2).mean().sqrt()
            scale = ("mul", TARGET_RMS / current) if current > 1e-8 else None  # a silent clip stays silent
        else:
            peak = clip.abs().max()
            scale = ("div", peak) if peak > 0 else None
        self._scales[index] = (weakref.ref(arr), scale)
        return scale

    @staticmethod
    def _apply(x: torch.Tensor, scale: tuple[str, torch.Tensor] | None) -> torch.Tensor:
        # element-wise, so scaling a crop gives the same samples as cropping the scaled clip
        if scale is None:
            return x.clone()
        return x * scale[1] if scale[0] == "mul" else x / scale[1]

    def clip(self, index: int) -> torch.Tensor:
        """The whole of file ``index``: mono float32 at ``self.sample_rate``, normalised."""
        arr, clip = self._raw(index)
        return self._apply(clip, self._scale(index, arr, clip)).contiguous()

    def sample(self, num_samples: int, generator: torch.Generator | None = None) -> torch.Tensor:
        _check_generator(generator)
        index = _randint(len(self.files), generator)
        arr, clip = self._raw(index)
        return self._apply(crop_or_loop(clip, num_samples, generator), self._scale(index, arr, clip))

    def __repr__(self) -> str:
        return f"FolderNoise({str(self.root)!r}, sample_rate={self.sample_rate}, files={len(self.files)})"


# -- synthesis -----------------------------------------------------------------------------------
def _known_kind(kind: str) -> bool:
    try:
        library.lookup(kind, "aug")
    except ValueError:
        return False
    return True


class SynthNoise(NoiseSource):
    """Distractors made here: ``kinds`` is drawn from uniformly (repeat a kind to draw it more often).

    A kind is one of :data:`SYNTH_KINDS` or any qualified name of the shared sound library
    (``sim.music``: the simulator's music). Every synthesised clip is scaled to RMS :data:`TARGET_RMS`;
    frequencies stay below 0.45 x ``sample_rate``. With ``bank == 0`` every request is synthesised afresh (a few
    ms a clip, ~15 ms for babble). With ``bank > 0`` clips come from a bank of ``bank`` clips of ``bank_seconds``,
    clip ``i`` always the same (made from seed ``i`` on first use and kept), cropped or looped to the request at
    random, like a folder of recordings: after warm-up a batch costs almost nothing. Either way a call's
    output depends only on the generator's state.
    """

    def __init__(self, sample_rate: int, kinds: Sequence[str] = SYNTH_KINDS, *, bank: int = 0, bank_seconds: float = 4.0):
        if sample_rate < 1000:
            raise ValueError(f"sample_rate must be at least 1000 Hz for synthesised noise, got {sample_rate}")
        kinds = list(kinds)
        if not kinds:
            raise ValueError(f"kinds must name at least one of {', '.join(SYNTH_KINDS)}")
        unknown = [k for k in kinds if not _known_kind(k)]
        if unknown:
            raise ValueError(
                f"unknown synthesised noise kind(s) {unknown}; expected some of {', '.join(SYNTH_KINDS)} "
                f"(or a qualified name: {', '.join(library.names())})"
            )
        if bank < 0 or not bank_seconds > 0:
            raise ValueError(f"bank must be >= 0 and bank_seconds > 0, got {bank} and {bank_seconds}")
        self.sample_rate = int(sample_rate)
        self.kinds = kinds
        self.bank = int(bank)
        self.bank_samples = max(1, int(round(bank_seconds * sample_rate)))
        self._bank: dict[int, torch.Tensor] = {}

    def synthesise(self, kind: str, num_samples: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """One clip of a given kind, float32 ``[num_samples]``."""
        _check_generator(generator)
        if not _known_kind(kind):
            raise ValueError(f"unknown synthesised noise kind {kind!r}; expected one of {', '.join(SYNTH_KINDS)}")
        if num_samples == 0:
            return torch.zeros(0)
        x = library.synthesise(kind, num_samples, self.sample_rate, generator, family="aug", rms=TARGET_RMS)
        return torch.from_numpy(x)

    def bank_clip(self, index: int) -> torch.Tensor:
        """Clip ``index`` of the bank: kind ``kinds[index % len(kinds)]``, made from seed ``index``."""
        if index not in self._bank:
            kind = self.kinds[index % len(self.kinds)]
            self._bank[index] = self.synthesise(kind, self.bank_samples, torch.Generator().manual_seed(index))
        return self._bank[index]

    def warm_up(self) -> int:
        """Synthesise every clip of the bank not yet made (256 clips of 4 s: a few seconds, once)."""
        missing = [i for i in range(self.bank) if i not in self._bank]
        for i in missing:
            self.bank_clip(i)
        return len(missing)

    def sample(self, num_samples: int, generator: torch.Generator | None = None) -> torch.Tensor:
        if self.bank:
            return crop_or_loop(self.bank_clip(_randint(self.bank, generator)), num_samples, generator)
        return self.synthesise(self.kinds[_randint(len(self.kinds), generator)], num_samples, generator)

    def __repr__(self) -> str:
        return f"SynthNoise(sample_rate={self.sample_rate}, kinds={self.kinds}, bank={self.bank})"


