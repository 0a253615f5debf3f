"""Where a LeRobot dataset's stereo audio is, and which samples each frame has heard: no LeRobot, no torch.

LeRobot 0.4 has no audio feature, so the audio is one WAV file per episode beside the dataset, all channels kept
(interleaved in the file, channel-first here; never mixed or averaged), at the recording's rate. Two ways to find it:

- **soundact's export** (``soundact data export-lerobot``): meta/info.json has a top-level ``audio`` entry (file
  pattern, sample rate, channels) and every data row an ``audio_index`` column: the first sample of the episode's WAV
  after what frame t has heard. The window of frame t is the ``audio_seconds`` ending there.
- **any LeRobot v3 dataset with WAV files** (``policy.audio_dir``, ``policy.audio_pattern``, ``policy.audio_offset_s``):
  sample 0 of an episode's file is at ``audio_offset_s`` of its time, and frame t's end is the first sample at or after
  its timestamp, ``ceil((timestamp - offset) * rate)``.

Both rules are the ones ``soundact data import-lerobot`` applies (:func:`soundact.data.bridges.lerobot.import_lerobot`),
so a dataset trained on through LeRobot and the same dataset imported into a soundact store give the policy the same
samples. The windows themselves are cut in :mod:`.audio_windows`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from soundact.data.bridges.lerobot import AUDIO_INDEX, AUDIO_PATTERN

from .spec_mapping import PluginConfigError

# the two frame columns the rules above read, besides LeRobot's own index columns
INDEX_COLUMN, TIME_COLUMN = AUDIO_INDEX, "soundact.timestamp"


@dataclass(frozen=True)
class AudioLayout:
    """The audio of a dataset: ``files[e]`` is episode e's WAV; every file at ``sample_rate`` with ``channels``."""

    files: tuple[Path, ...]
    sample_rate: int
    channels: int
    index_column: str | None  # "audio_index": the per-frame ends the dataset carries; None: from the timestamps
    time_column: str | None  # the dataset's own timestamps (soundact's export), used when the ends are computed
    offset_s: float  # where sample 0 of each file is in its episode's time
    source: str  # where the layout came from, for messages

    def frame_ends(self, frames: Mapping[str, np.ndarray], fps: float) -> np.ndarray:
        """The end sample (exclusive) of each frame's window, from the frame columns (``episode_index``,
        ``frame_index``, ``timestamp``, and ``audio_index`` / ``soundact.timestamp`` where the layout uses them);
        not yet clipped to each file's length (:class:`.audio_windows.AudioWindows` does, as the import does)."""
        if self.index_column is not None:
            if self.index_column not in frames:
                raise PluginConfigError([(f"dataset column {self.index_column!r}", f"missing in the data files; "
                                                                                   f"{self.source} says it is there")])
            return np.asarray(frames[self.index_column], dtype=np.int64)
        grid = np.asarray(frames["frame_index"], dtype=np.float64) / float(fps)
        ts = np.asarray(frames["timestamp"], dtype=np.float64) if "timestamp" in frames else grid
        # LeRobot's timestamps are float32 k / fps: the exact grid value where they are on it (as the import does)
        ts = np.where(np.abs(ts - grid) < 1e-4, grid, ts)
        if self.time_column is not None and self.time_column in frames:
            ts = np.asarray(frames[self.time_column], dtype=np.float64)
        return np.ceil((ts - self.offset_s) * self.sample_rate - 1e-6).astype(np.int64)


def wav_header(path: Path, where: str) -> tuple[int, int, int]:
    """(rate, channels, samples) of a WAV file, its data memory-mapped, not read."""
    from scipy.io import wavfile

    if not path.is_file():
        raise PluginConfigError([(where, f"audio file {path} does not exist")])
    try:
        rate, data = wavfile.read(str(path), mmap=True)
    except Exception as exc:  # noqa: BLE001 - scipy raises ValueError, struct errors, EOFError...
        raise PluginConfigError([(where, f"audio file {path} cannot be read as WAV: {type(exc).__name__}: {exc}")]) from None
    channels = 1 if data.ndim == 1 else int(data.shape[1])
    n = int(data.shape[0])
    del data
    return int(rate), channels, n


def audio_layout(root: str | Path, info: Mapping[str, Any], num_episodes: int, *, audio_dir: str | None = None,
                 audio_pattern: str | None = None, audio_offset_s: float | None = None) -> AudioLayout | None:
    """The dataset's audio (see the module docstring), or None when it has none (no ``audio`` entry in info.json and
    no ``audio_dir``). Every episode's file must exist, all at one rate and channel count (read from the headers)."""
    root = Path(root)
    ours = info.get("audio") if isinstance(info.get("audio"), dict) else None
    if audio_dir is None:
        if ours is None or "path" not in ours:
            return None
        template, source = str(root / str(ours["path"])), f"{root / 'meta' / 'info.json'} ('audio' entry)"
    else:
        folder = Path(audio_dir)
        template = str((folder if folder.is_absolute() else root / folder) / (audio_pattern or AUDIO_PATTERN))
        source = "policy.audio_dir / policy.audio_pattern"
    if audio_offset_s is not None and not math.isfinite(audio_offset_s):
        raise PluginConfigError([("policy.audio_offset_s", f"must be a finite number of seconds, got {audio_offset_s!r}")])
    files = []
    for e in range(num_episodes):
        try:
            files.append(Path(template.format(episode_index=e, index=e)))
        except (KeyError, IndexError, ValueError) as exc:
            raise PluginConfigError([("policy.audio_pattern", f"{template!r} cannot be filled in ({type(exc).__name__}: "
                                                              f"{exc}); use {{episode_index}}, e.g. {AUDIO_PATTERN}")]) from None
    missing = [(e, p) for e, p in enumerate(files) if not p.is_file()]
    if missing:
        shown = "; ".join(f"episode {e}: {p}" for e, p in missing[:5]) + (" ..." if len(missing) > 5 else "")
        raise PluginConfigError([(source, f"{len(missing)} of {len(files)} episodes have no audio file ({shown})")])
    headers = [wav_header(p, f"episode {e}") for e, p in enumerate(files)]
    rate, channels = headers[0][:2] if headers else (0, 0)
    for e, (r, c, _) in enumerate(headers):
        if (r, c) != (rate, channels):
            raise PluginConfigError([(f"episode {e}", f"audio file {files[e]} is at {r} Hz with {c} channels; episode "
                                                      f"0's is at {rate} Hz with {channels}")])
    use_index = ours is not None and ours.get("index_column") == INDEX_COLUMN and audio_offset_s is None
    if use_index and ours is not None and ours.get("sample_rate") not in (None, rate):
        raise PluginConfigError([(source, f"the audio files are at {rate} Hz but the dataset's audio_index counts "
                                          f"samples at {ours.get('sample_rate')} Hz; set policy.audio_offset_s to compute "
                                          "the indices from the timestamps instead")])
    time_column = ours.get("time_column") if ours is not None else None
    return AudioLayout(files=tuple(files), sample_rate=rate, channels=channels,
                       index_column=INDEX_COLUMN if use_index else None,
                       time_column=time_column if isinstance(time_column, str) else None,
                       offset_s=0.0 if audio_offset_s is None else float(audio_offset_s), source=source)


def check_audio(spec: Any, layout: AudioLayout | None, root: str | Path) -> None:
    """The dataset's audio against the spec (a :class:`soundact.specs.PolicySpec`): present if the spec hears,
    enough channels for its encoder (none is ever duplicated or averaged to make up a count), and at a rate the
    spec's window can be resampled down to exactly as ``soundact train`` does."""
    if spec.audio_encoder is None:
        return
    o = spec.observation
    if layout is None:
        raise PluginConfigError([("dataset audio", f"the spec {spec.name!r} has an audio encoder "
                                                   f"({spec.audio_encoder.name!r}) but the dataset at {root} has no audio: "
                                                   "its meta/info.json has no 'audio' entry (soundact's exporter writes "
                                                   "one) and policy.audio_dir is not set")])
    problems = []
    if layout.channels < o.audio_channels:
        kind = {1: "a mono", 2: "a stereo"}.get(layout.channels, f"a {layout.channels}-channel")
        problems.append(("dataset audio channels", f"the dataset's audio ({layout.source}) is {kind} recording, the "
                                                   f"spec's {spec.audio_encoder.name!r} encoder takes "
                                                   f"observation.audio_channels = {o.audio_channels}; no channel is "
                                                   "duplicated or averaged to make up the count"))
    if layout.sample_rate < o.audio_rate:
        problems.append(("dataset audio sample_rate", f"the dataset's audio is at {layout.sample_rate} Hz, below the "
                                                      f"spec's observation.audio_rate {o.audio_rate} Hz (upsampling "
                                                      "invents nothing): lower the spec's audio_rate with an overlay"))
    samples = o.audio_rate * o.audio_seconds
    if abs(samples - round(samples)) > 1e-6:
        problems.append(("observation.audio_seconds", f"{o.audio_seconds} s at {o.audio_rate} Hz is not a whole "
                                                      "number of samples"))
    if problems:
        raise PluginConfigError(problems)
