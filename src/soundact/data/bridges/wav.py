"""Per-episode WAV side files: the audio of a LeRobot dataset, which has no audio of its own.

scipy's reader and writer (scipy is a core dependency): float32 WAV is exact; int16 is scaled by 32768, so a sample
in [-1, 1) comes back within 0.5 / 32768 (values beyond full scale are clipped).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from . import BridgeError

SAMPLE_FORMATS = ("float32", "int16")
log = logging.getLogger(__name__)


def write_wav(path: Path, audio: np.ndarray, rate: int, sample_format: str = "float32") -> None:
    """Write channel-first float audio [C, n] as a WAV file (interleaved, as WAV stores it)."""
    from scipy.io import wavfile

    if sample_format not in SAMPLE_FORMATS:
        raise BridgeError(f"audio sample format must be one of {', '.join(SAMPLE_FORMATS)}, got {sample_format!r}")
    frames = np.ascontiguousarray(np.asarray(audio, dtype=np.float32).T)
    if sample_format == "int16":
        scaled = np.round(frames * 32768.0)
        clipped = int(np.count_nonzero((scaled < -32768) | (scaled > 32767)))
        if clipped:
            log.warning("%s: %d of %d samples are beyond full scale and are clipped in int16 (float32 keeps them)",
                        path, clipped, scaled.size)
        frames = np.clip(scaled, -32768, 32767).astype(np.int16)
    path.parent.mkdir(parents=True, exist_ok=True)
    wavfile.write(str(path), int(rate), frames)


def read_wav(path: Path, where: str) -> tuple[int, np.ndarray]:
    """(sample rate, float32 [C, n]) of a WAV file; ``where`` says which episode it belongs to in errors."""
    from scipy.io import wavfile

    if not path.is_file():
        raise BridgeError(f"{where}: audio file {path} does not exist")
    try:
        rate, data = wavfile.read(str(path))
    except Exception as exc:  # noqa: BLE001 - scipy raises ValueError, struct errors, EOFError...
        raise BridgeError(f"{where}: audio file {path} cannot be read as WAV: {type(exc).__name__}: {exc}") from None
    data = np.asarray(data)
    if data.ndim == 1:
        data = data[:, None]
    kind = data.dtype
    if kind == np.uint8:  # 8-bit WAV is unsigned, centred on 128
        audio = (data.astype(np.float32) - 128.0) / 128.0
    elif np.issubdtype(kind, np.integer):
        audio = data.astype(np.float32) / float(2 ** (8 * kind.itemsize - 1))
    elif np.issubdtype(kind, np.floating):
        audio = data.astype(np.float32)
    else:
        raise BridgeError(f"{where}: audio file {path} has samples of type {kind}, which is not audio")
    if audio.size and not np.all(np.isfinite(audio)):
        raise BridgeError(f"{where}: audio file {path} has non-finite samples")
    return int(rate), np.ascontiguousarray(audio.T)
