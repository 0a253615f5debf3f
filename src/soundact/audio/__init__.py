"""Audio shared by the simulator and the augmentations: reading files, and the one library of distractor sounds.

- :mod:`.io`: :func:`read_audio` (WAV/FLAC through soundfile, one integer scaling, mono or all channels, one
  resampler, one byte-bounded cache, :class:`AudioFileError` for every bad file), :func:`audio_info`.
- :mod:`.library`: every synthesised distractor by qualified name (``sim.music``, ``aug.chords``, ...), made by
  :func:`synthesise`; :mod:`.sim_synths` and :mod:`.aug_synths` hold the two families' generators.
"""

from .io import DEFAULT_CACHE, AudioCache, AudioFileError, AudioInfo, audio_info, read_audio, resample
from .library import SOUNDS, Sound, UnknownSoundError, lookup, names, synthesise

__all__ = [
    "DEFAULT_CACHE",
    "SOUNDS",
    "AudioCache",
    "AudioFileError",
    "AudioInfo",
    "Sound",
    "UnknownSoundError",
    "audio_info",
    "lookup",
    "names",
    "read_audio",
    "resample",
    "synthesise",
]
