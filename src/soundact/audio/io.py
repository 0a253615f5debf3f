"""Reading audio files: one reader, one integer scaling, one resampler, one cache, one error type.

:func:`read_audio` is what the simulator's WAV distractors (:class:`soundact.sim.sounds.WavLibrary`) and the
augmentations' noise folders (:class:`soundact.augment.noise_sources.FolderNoise`) read files with:

- **decoding**: soundfile (libsndfile), WAV (including WAVE_FORMAT_EXTENSIBLE) and FLAC. Samples come back as
  float32 in [-1, 1): integer PCM is divided by its full scale, 2 ** (bits - 1) (int16 / 32768, int24 / 2 ** 23,
  int32 / 2 ** 31, unsigned 8-bit (x - 128) / 128), so a file reads at the same level whatever its bit depth;
  float files are kept as stored.
- **channels**: ``channels="mono"`` averages them, ``channels="keep"`` returns ``[frames, channels]``.
- **rate**: resampled with ``torchaudio.functional.resample`` (the windowed-sinc kernel the data pipeline's
  ``torchaudio.transforms.Resample`` uses) when the file's rate is not the one asked for.
- **cache**: decoded, resampled arrays in a least-recently-used cache bounded in bytes, keyed by the file's
  resolved path, modification time and size and the rate and channel mode asked for (an edited file is re-read).
  Cached arrays are read-only, so no caller can change what the next one gets.
- **errors**: every problem with a file is an :class:`AudioFileError` (a :class:`~soundact.SoundactError` and a
  ``ValueError``) whose message starts with the file's path and says what is wrong: missing or unreadable, empty,
  not a WAV/FLAC file, an unsupported sample format, truncated, no samples, NaN or infinite samples.
"""

from __future__ import annotations

import os
import re
import stat
import threading
from collections import OrderedDict
from collections.abc import Hashable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from ..errors import SoundactError

__all__ = [
    "AudioCache",
    "AudioFileError",
    "AudioInfo",
    "DEFAULT_CACHE",
    "FORMATS",
    "SUBTYPES",
    "audio_info",
    "read_audio",
    "resample",
]

#: container formats read (soundfile's names; WAVEX is WAV with the extensible header)
FORMATS = ("WAV", "WAVEX", "FLAC")
#: sample formats read (soundfile's subtype names)
SUBTYPES = ("PCM_U8", "PCM_S8", "PCM_16", "PCM_24", "PCM_32", "FLOAT", "DOUBLE")

Channels = Literal["mono", "keep"]


class AudioFileError(SoundactError, ValueError):
    """An audio file that cannot be used; ``path`` is the file, ``problem`` what is wrong with it."""

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")

    def __reduce__(self):  # picklable with its two arguments (DataLoader workers send errors across processes)
        return type(self), (self.path, self.problem)


@dataclass(frozen=True)
class AudioInfo:
    """What a file's header says."""

    path: Path
    sample_rate: int
    channels: int
    frames: int
    format: str  # "WAV", "WAVEX" or "FLAC"
    subtype: str  # "PCM_16", "FLOAT", ...

    @property
    def seconds(self) -> float:
        return self.frames / self.sample_rate


def _soundfile():
    import soundfile

    return soundfile


def _stat(path: str | os.PathLike) -> os.stat_result:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise AudioFileError(path, "no such file") from None
    except OSError as exc:
        raise AudioFileError(path, f"cannot read the file ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        raise AudioFileError(path, "is not a file")
    return st


# libsndfile reads a WAV whose data chunk is cut short without an error (it takes the frames that are there);
# its log then has a line "data : <size in the header> (should be <bytes present>)"
_DATA_SIZE_LOG = re.compile(r"^data\s*:\s*(\d+)\s*\(should be (\d+)\)", re.MULTILINE)
# sizes that streaming writers leave in the header when they cannot seek back: not a truncation
_PLACEHOLDER_SIZES = (0, 0xFFFFFFFF, 0x7FFFFFFF)


def audio_info(path: str | os.PathLike) -> AudioInfo:
    """A file's header, checked: cheap (no samples are decoded), so a bad file can fail before any use."""
    sf = _soundfile()
    path = Path(path)
    st = _stat(path)
    if st.st_size == 0:
        raise AudioFileError(path, "the file is empty (0 bytes)")
    try:
        info = sf.info(str(path))
    except (sf.LibsndfileError, RuntimeError, TypeError) as exc:
        raise AudioFileError(path, f"not a WAV or FLAC file that can be read ({_reason(exc)})") from None
    if info.format not in FORMATS:
        raise AudioFileError(path, f"the file is {info.format_info} ({info.format}); expected WAV or FLAC")
    if info.subtype not in SUBTYPES:
        raise AudioFileError(
            path,
            f"unsupported sample format {info.subtype} ({info.subtype_info}); "
            f"expected integer PCM (8/16/24/32-bit) or float (32/64-bit)",
        )
    if info.channels < 1 or info.samplerate < 1:
        raise AudioFileError(path, f"invalid header (channels={info.channels}, sample rate={info.samplerate})")
    if info.frames == 0:
        raise AudioFileError(path, "the file holds no audio samples")
    cut = _DATA_SIZE_LOG.search(info.extra_info or "") if info.format in ("WAV", "WAVEX") else None
    if cut is not None:
        claimed, present = int(cut.group(1)), int(cut.group(2))
        if claimed > present and claimed not in _PLACEHOLDER_SIZES:
            raise AudioFileError(
                path, f"truncated: its header announces {claimed} bytes of audio, the file holds {present}"
            )
    return AudioInfo(path, int(info.samplerate), int(info.channels), int(info.frames), info.format, info.subtype)


def _reason(exc: BaseException) -> str:
    text = str(exc).strip()
    # soundfile prefixes libsndfile's own words with the path, which the error already names
    return text.split(": ", 1)[1] if text.startswith("Error opening") and ": " in text else text


class AudioCache:
    """Least-recently-used arrays, at most ``max_bytes`` in all; an array larger than that is not kept."""

    def __init__(self, max_bytes: int):
        if max_bytes < 0:
            raise ValueError(f"max_bytes must be >= 0, got {max_bytes}")
        self.max_bytes = int(max_bytes)
        self.bytes = 0
        self.hits = 0
        self.misses = 0
        self._items: OrderedDict[Hashable, np.ndarray] = OrderedDict()
        self._lock = threading.Lock()  # DataLoader threads and the simulator may share it

    def get(self, key: Hashable) -> np.ndarray | None:
        with self._lock:
            x = self._items.get(key)
            if x is None:
                self.misses += 1
                return None
            self._items.move_to_end(key)
            self.hits += 1
            return x

    def put(self, key: Hashable, value: np.ndarray) -> None:
        size = int(value.nbytes)
        with self._lock:
            old = self._items.pop(key, None)
            if old is not None:
                self.bytes -= int(old.nbytes)
            if size > self.max_bytes:
                return
            self._items[key] = value
            self.bytes += size
            while self.bytes > self.max_bytes:
                _, dropped = self._items.popitem(last=False)
                self.bytes -= int(dropped.nbytes)

    def keys(self) -> list[Hashable]:
        """Keys from least to most recently used."""
        with self._lock:
            return list(self._items)

    def __iter__(self) -> Iterator[Hashable]:
        return iter(self.keys())

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self.bytes = 0

    def __len__(self) -> int:
        return len(self._items)

    def __repr__(self) -> str:
        return f"AudioCache({len(self)} arrays, {self.bytes} of {self.max_bytes} bytes, {self.hits} hits)"


#: the cache read_audio uses unless given another (or None): 256 MiB
DEFAULT_CACHE = AudioCache(256 * 2**20)
_DEFAULT = object()


def resample(x: np.ndarray, orig_rate: int, new_rate: int) -> np.ndarray:
    """``x`` (``[frames]`` or ``[frames, channels]``, float32) from ``orig_rate`` to ``new_rate`` Hz."""
    import torch
    import torchaudio.functional as AF

    if orig_rate == new_rate:
        return x
    t = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
    if t.ndim == 1:
        return AF.resample(t, int(orig_rate), int(new_rate)).numpy()
    return AF.resample(t.T.contiguous(), int(orig_rate), int(new_rate)).T.contiguous().numpy()


def read_audio(
    path: str | os.PathLike,
    rate: int | None = None,
    *,
    channels: Channels = "mono",
    cache: AudioCache | None = _DEFAULT,  # type: ignore[assignment]
) -> np.ndarray:
    """A WAV or FLAC file as float32 at ``rate`` Hz (the file's own rate when None).

    ``channels="mono"``: ``[frames]``, the channels averaged; ``"keep"``: ``[frames, channels]``. The result is
    read-only (it may be the cached array): copy it to change it. ``cache`` is :data:`DEFAULT_CACHE` unless
    another :class:`AudioCache` is given; None reads the file every time.
    """
    if channels not in ("mono", "keep"):
        raise ValueError(f"channels must be 'mono' or 'keep', got {channels!r}")
    if rate is not None and (isinstance(rate, bool) or int(rate) != rate or rate < 1):
        raise ValueError(f"rate must be a positive whole number of Hz or None, got {rate!r}")
    if cache is _DEFAULT:
        cache = DEFAULT_CACHE
    # a cache hit costs one stat: it runs per draw in augmentation (abspath makes no system call)
    st = _stat(path)
    key = (os.path.abspath(path), st.st_mtime_ns, st.st_size, None if rate is None else int(rate), channels)
    if cache is not None:
        hit = cache.get(key)
        if hit is not None:
            return hit
    x = _decode(Path(path), rate, channels)
    x.setflags(write=False)
    if cache is not None:
        cache.put(key, x)
    return x


def _decode(path: Path, rate: int | None, channels: Channels) -> np.ndarray:
    sf = _soundfile()
    info = audio_info(path)
    try:
        data, file_rate = sf.read(str(path), dtype="float32", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, ValueError) as exc:
        raise AudioFileError(path, f"cannot decode the audio data ({_reason(exc)})") from None
    if data.shape[0] == 0:
        raise AudioFileError(path, "the file holds no audio samples")
    if data.shape[0] < info.frames:
        raise AudioFileError(path, f"truncated: {data.shape[0]} of the {info.frames} frames its header announces")
    bad = ~np.isfinite(data)
    if bad.any():
        frame, ch = (int(i) for i in np.argwhere(bad)[0])
        raise AudioFileError(
            path, f"contains {int(bad.sum())} NaN or infinite sample(s), the first at frame {frame}, channel {ch}"
        )
    if channels == "mono":
        if data.shape[1] == 1:
            x = np.ascontiguousarray(data[:, 0])
        else:
            import torch

            # averaged as float32 in torch, the way the noise folders always did it (bit-identical draws)
            x = torch.from_numpy(data).mean(dim=1).numpy()
    else:
        x = np.ascontiguousarray(data)
    if rate is not None and int(rate) != int(file_rate):
        x = resample(x, int(file_rate), int(rate))
    return x
