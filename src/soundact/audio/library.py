"""One library of distractor sounds, drawn from by the simulator's scenarios and by the audio augmentations.

Every sound has a qualified name ``<family>.<kind>`` and is made by :func:`synthesise` with one signature,
``synthesise(name, n, rate, rng, rms=...)`` -> float32 ``[n]``. There are two families:

- ``sim``: music, conversation, keyboard, alarm, beep (:mod:`.sim_synths`, numpy, driven by a
  ``numpy.random.Generator``, RMS 0.25): the simulator's distractors, the paper's five kinds;
- ``aug``: tone, beep, babble, clicks, chords (:mod:`.aug_synths`, torch, driven by a ``torch.Generator``,
  RMS 0.1): the augmentations' noise bank.

They stay two families because each is pinned to its own random-number stream: merging, say, ``sim.music`` and
``aug.chords`` into one generator would change either the simulator's episodes (and so the demo's result) or the
augmentations' draws for the same seeds. Either family is usable from either side: a generator of the other
kind is seeded from the caller's (one draw from it), and the clip is scaled to the RMS the caller asks for.
A short name (``music``) is looked up in the caller's own family; ``beep`` exists in both.

Recorded clips (ESC-50 or any folder of WAV/FLAC files) are read by :func:`soundact.audio.read_audio`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from ..errors import SoundactError
from . import aug_synths, sim_synths

__all__ = ["FAMILIES", "SOUNDS", "Sound", "UnknownSoundError", "lookup", "names", "synthesise"]

Family = Literal["sim", "aug"]


class UnknownSoundError(SoundactError, ValueError):
    """A sound name that is not in the library."""


@dataclass(frozen=True)
class Sound:
    name: str  # qualified, "sim.music"
    family: Family
    kind: str  # "music"
    generate: Callable  # the family's own generator: (n, rate, rng) with the family's kind of rng
    rms: float  # the level the family scales its clips to
    description: str


#: family -> (its kinds, its RMS, its generators)
FAMILIES: dict[str, tuple[tuple[str, ...], float, dict[str, Callable]]] = {
    "sim": (sim_synths.KINDS, sim_synths.REFERENCE_RMS, sim_synths.GENERATORS),
    "aug": (aug_synths.KINDS, aug_synths.TARGET_RMS, aug_synths.GENERATORS),
}

#: every sound, by qualified name
SOUNDS: dict[str, Sound] = {
    f"{fam}.{kind}": Sound(f"{fam}.{kind}", fam, kind, gens[kind], rms, (gens[kind].__doc__ or "").split("\n")[0])  # type: ignore[arg-type]
    for fam, (kinds, rms, gens) in FAMILIES.items()
    for kind in kinds
}


def names(family: Family | None = None) -> tuple[str, ...]:
    """Qualified names, of one family or all."""
    return tuple(n for n, s in SOUNDS.items() if family is None or s.family == family)


def lookup(name: str, family: Family | None = None) -> Sound:
    """The sound ``name``: qualified (``aug.chords``), or a kind of ``family`` (``chords`` with family ``aug``)."""
    if family is not None and family not in FAMILIES:
        raise ValueError(f"family must be one of {', '.join(FAMILIES)}, got {family!r}")
    if isinstance(name, str):
        if name in SOUNDS:
            return SOUNDS[name]
        if family is not None and f"{family}.{name}" in SOUNDS:
            return SOUNDS[f"{family}.{name}"]
    short = f"{', '.join(FAMILIES[family][0])}, or a qualified name: " if family is not None else ""
    raise UnknownSoundError(f"unknown distractor kind {name!r}; expected one of {short}{', '.join(SOUNDS)}")


def _numpy_rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, torch.Generator):  # one draw from the caller's torch stream seeds it
        return np.random.default_rng(int(torch.randint(0, 2**62, (1,), generator=rng).item()))
    raise TypeError(f"rng must be a numpy.random.Generator or a torch.Generator, got {type(rng).__name__}")


def _torch_generator(rng) -> torch.Generator | None:
    if rng is None or isinstance(rng, torch.Generator):
        if rng is not None and rng.device.type != "cpu":
            raise ValueError(f"sounds are made on the CPU: pass a CPU torch.Generator (got one on {rng.device})")
        return rng
    if isinstance(rng, np.random.Generator):  # one draw from the caller's numpy stream seeds it
        return torch.Generator().manual_seed(int(rng.integers(0, 2**62)))
    raise TypeError(f"rng must be a numpy.random.Generator or a torch.Generator, got {type(rng).__name__}")


def synthesise(
    name: str,
    n: int,
    rate: int,
    rng: np.random.Generator | torch.Generator | None,
    *,
    family: Family | None = None,
    rms: float | None = None,
) -> np.ndarray:
    """``n`` samples of sound ``name`` at ``rate`` Hz: float32, at RMS ``rms`` (the sound's family's own when None).

    ``rng`` is either kind of generator; a sound of the other family's kind is seeded from one draw of it.
    A sound of its own family at its family's RMS is exactly what that family always made.
    """
    sound = lookup(name, family)
    if isinstance(n, bool) or int(n) != n or n < 0:
        raise ValueError(f"n must be a whole number of samples >= 0, got {n!r}")
    if isinstance(rate, bool) or int(rate) != rate or rate < 1:
        raise ValueError(f"rate must be a positive whole number of Hz, got {rate!r}")
    target = sound.rms if rms is None else float(rms)
    if n == 0:
        return np.zeros(0, np.float32)
    if sound.family == "sim":
        x = sound.generate(int(n), int(rate), _numpy_rng(rng))  # float32 at REFERENCE_RMS already
        return x if target == sound.rms else (x * (target / sound.rms)).astype(np.float32)
    y = sound.generate(int(n), int(rate), _torch_generator(rng))
    return aug_synths._scale_to_rms(y, target).float().numpy()
