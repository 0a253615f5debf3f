"""Each frame's audio window ``[C, S]`` from a LeRobot dataset's WAV files, cut as ``soundact train`` cuts it.

The window of a frame is the spec's ``audio_seconds`` ending at the frame's end sample (:mod:`.dataset_audio`), at
the spec's ``audio_rate``, the first ``audio_channels`` channels, zeros before the episode's first sample. An
episode's whole WAV is resampled once with soundact's own :class:`~soundact.data.windows.WindowResampler` (the
recording's rate -> the spec's) and kept in memory, and windows are slices of it: the path ``ObservationWindows``
takes for every dataset that fits in memory, so the samples are the same, bit for bit. Channels are never mixed;
at equal rates a window is the WAV's samples themselves. No LeRobot.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import torch

from soundact.data.bridges import BridgeError
from soundact.data.bridges.wav import read_wav
from soundact.data.windows import WindowResampler
from soundact.specs import ObservationSpec

from .dataset_audio import AudioLayout
from .dataset_frames import FrameTable
from .spec_mapping import PluginConfigError

DEFAULT_CACHE_BYTES = 2 * 2**30  # resampled episodes kept; beyond it the least recently used is dropped (and re-read)


class AudioWindows:
    """``windows(index)`` -> float32 ``[B, C, S]`` for LeRobot's global frame indices."""

    def __init__(self, layout: AudioLayout, frames: FrameTable, observation: ObservationSpec,
                 cache_bytes: int = DEFAULT_CACHE_BYTES):
        self.layout, self.frames, self.obs = layout, frames, observation
        self.channels, self.samples = observation.audio_channels, observation.audio_samples
        self._resampler = WindowResampler(layout.sample_rate, observation.audio_rate)
        self._cache: OrderedDict[int, tuple[torch.Tensor, int]] = OrderedDict()
        self._cache_bytes, self._limit = 0, int(cache_bytes)

    def _episode(self, e: int) -> tuple[torch.Tensor, int]:
        """(episode e's whole audio at the spec's rate [C, n'], its length in the file's samples)."""
        hit = self._cache.get(e)
        if hit is not None:
            self._cache.move_to_end(e)
            return hit
        if not 0 <= e < len(self.layout.files):
            raise PluginConfigError([("batch 'episode_index'", f"episode {e} has no audio file ({len(self.layout.files)} "
                                                               "episodes have one)")])
        path = self.layout.files[e]
        try:
            rate, audio = read_wav(path, f"episode {e}")
        except BridgeError as exc:
            raise PluginConfigError([(f"episode {e}", str(exc))]) from None
        if rate != self.layout.sample_rate or audio.shape[0] < self.channels:
            raise PluginConfigError([(f"episode {e}", f"audio file {path} is at {rate} Hz with {audio.shape[0]} channels; "
                                                      f"expected {self.layout.sample_rate} Hz and at least {self.channels}")])
        n = audio.shape[1]
        c = self.channels
        rs = self._resampler
        whole = rs.span(lambda a, b: audio[:c, a:b], n, 0, rs.end_index(n))
        entry = (whole, n)
        self._cache[e] = entry
        self._cache_bytes += whole.numel() * whole.element_size()
        while self._cache_bytes > self._limit and len(self._cache) > 1:
            _, (old, _) = self._cache.popitem(last=False)
            self._cache_bytes -= old.numel() * old.element_size()
        return entry

    def window(self, episode: int, end: int, out: torch.Tensor | None = None) -> torch.Tensor:
        """The window ending at file sample ``end`` of ``episode`` (clipped to the file, as the import clips it),
        written into ``out`` (zeros, ``[C, S]``) when given."""
        whole, n = self._episode(int(episode))
        j1 = self._resampler.end_index(int(np.clip(end, 0, n)))
        j0 = j1 - self.samples
        if out is None:
            out = torch.zeros((self.channels, self.samples), dtype=torch.float32)
        lo, hi = max(j0, 0), min(j1, whole.shape[1])
        if hi > lo:
            out[:, lo - j0 : hi - j0] = whole[:, lo:hi]
        return out

    def windows(self, index: np.ndarray | torch.Tensor) -> torch.Tensor:
        """The windows of LeRobot frames ``index`` (global frame numbers), stacked: float32 ``[B, C, S]``."""
        idx = index.detach().cpu().numpy() if isinstance(index, torch.Tensor) else np.asarray(index)
        idx = idx.reshape(-1).astype(np.int64)
        episodes, ends = self.frames.episodes(idx), self.frames.audio_ends(idx)
        out = torch.zeros((len(idx), self.channels, self.samples), dtype=torch.float32)
        for b, (e, t) in enumerate(zip(episodes, ends)):
            self.window(e, t, out[b])
        return out
