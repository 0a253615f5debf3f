"""Training samples: observation windows and action trajectories over an :class:`EpisodeStore`.

One item per step t of every selected episode (as the paper, after Diffusion Policy and ManiWAV), except the
steps of an episode's held start (its info's ``hold_steps``: the memory settings hold the arm still while the
alarm rings, and their recorded "stay" is the env's, not a demonstration). Those steps' observations stay in the
later items' windows and memory history; they are not targets, because while the alarm is heard the expert of an
ordinary episode moves, and a policy trained on both learns to stand still at the sound (docs/memory.md).

- ``image``: the ``n_obs_steps`` frames ending at t, resized to ``image_size``; float32 [T, 3, H, W] in
  [0, 1] (or uint8 0..255 with ``image_dtype="uint8"``, a quarter of the bytes through a DataLoader).
  Before the episode's first step the first frame is repeated.
- ``state``: float32 [T, D], the same steps, padded the same way.
- ``audio``: float32 [C, S], the ``audio_seconds`` ending at ``audio_index[t]``, at the policy's
  ``audio_rate``; zeros where the window reaches before the episode's first sample.
- ``action``: float32 [horizon, A], the actions of steps t .. t + horizon - 1; past the episode's end padded
  with zeros (relative actions: "stay"; the default) or by repeating the last action. ``action_is_pad``
  (bool [horizon]) marks the padded steps.
- ``episode``, ``step``: where the item comes from.
- with an audio memory attached (:meth:`ObservationWindows.attach_memory`): ``history`` float32 [H, F], the memory's
  per-step features of the H steps ending at t; ``history_state`` [H, D] the states of those steps; and
  ``history_mask`` bool [H], False for the steps before the episode's start (left-padded).

Audio is resampled per window with a fixed sinc kernel (``torchaudio.transforms.Resample``, built once):
the window is read with a margin of the kernel's width on each side, aligned to the resampler's period,
so it equals the same span of the whole episode's stream resampled at once (checked by the tests), while
reading only a few chunks from disk per item.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import Dataset

from ..specs import ActionSpec, ObservationSpec
from .images import to_policy_images
from .store import DatasetError, EpisodeStore


class WindowResampler:
    """Resamples spans of a stream exactly as if the whole stream had been resampled at once.

    Output sample j (at ``new_rate``) sits at input time ``j * orig / new``. torchaudio's kernel is periodic:
    ``orig' = orig / gcd`` input samples make ``new' = new / gcd`` output samples, so a span of the input
    that starts at a multiple of ``orig'`` resamples to the matching span of the output, provided it carries
    ``width`` samples of context on each side.
    """

    def __init__(self, orig_rate: int, new_rate: int):
        import torchaudio

        self.orig_rate, self.new_rate = int(orig_rate), int(new_rate)
        g = math.gcd(self.orig_rate, self.new_rate)
        self.orig_p, self.new_p = self.orig_rate // g, self.new_rate // g
        self.identity = self.orig_rate == self.new_rate
        if not self.identity:
            self._resample = torchaudio.transforms.Resample(self.orig_rate, self.new_rate)
            # periods of context needed on each side of a span (plus one for the kernel's own length)
            self._margin = math.ceil(self._resample.width / self.orig_p) + 1

    def end_index(self, orig_index: int) -> int:
        """Output index of the first output sample at or after input index ``orig_index``."""
        return -((-orig_index * self.new_p) // self.orig_p)

    def span(self, read, n_orig: int, j0: int, j1: int) -> torch.Tensor:
        """Output samples ``[j0, j1)`` of a stream of ``n_orig`` input samples; ``read(a, b)`` returns input
        samples ``[a, b)`` (0 <= a <= b <= n_orig) as float32 [C, b - a]. Outside the stream is silence."""
        if self.identity:
            q0, q1 = j0, j1
            s0, s1 = j0, j1
        else:
            q0 = j0 // self.new_p - self._margin
            q1 = -((-j1) // self.new_p) + self._margin
            s0, s1 = q0 * self.orig_p, q1 * self.orig_p
        a, b = max(s0, 0), min(s1, n_orig)
        seg = read(a, b) if b > a else None
        c = seg.shape[0] if seg is not None else read(0, 0).shape[0]
        x = torch.zeros((c, s1 - s0), dtype=torch.float32)
        if seg is not None:
            x[:, a - s0 : b - s0] = torch.as_tensor(seg)
        if self.identity:
            return x
        y = self._resample(x)
        off = j0 - q0 * self.new_p
        out = y[:, off : off + (j1 - j0)]
        # output samples past the end of the stream do not exist in the whole-stream resample either
        n_out = -((-n_orig * self.new_p) // self.orig_p)
        if j1 > n_out:
            out[:, max(n_out - j0, 0) :] = 0
        if j0 < 0:
            out[:, : min(-j0, j1 - j0)] = 0  # before the stream: zero padding, as the format says
        return out


class ObservationWindows(Dataset):
    """A torch Dataset of (observation window, action trajectory) items over an episode store.

    ``store``: an :class:`EpisodeStore` or a path. ``observation`` / ``action``: the policy's specs.
    ``episodes``: which episodes to draw from (default all; e.g. a train/validation split).
    Spec and dataset are checked against each other here, not at the first batch.
    Where the spec asks for fewer state dims or audio channels than stored, the first ones are used.
    ``verify`` (default on) runs :meth:`EpisodeStore.verify` first, so a deleted, truncated or garbage chunk, or
    an episode whose audio is all zeros, is an error now rather than blank frames or silence in training;
    ``silent_audio=True`` accepts silent episodes (a policy that does not hear).
    """

    def __init__(
        self,
        store: EpisodeStore | str | Path,
        observation: ObservationSpec | None = None,
        action: ActionSpec | None = None,
        *,
        episodes: Sequence[int] | None = None,
        image_dtype: Literal["float32", "uint8"] = "float32",
        action_pad: Literal["zero", "repeat"] = "zero",
        in_memory: bool = False,
        verify: bool = True,
        silent_audio: bool = False,
    ):
        self.store = store if isinstance(store, EpisodeStore) else EpisodeStore.open(store)
        self.obs = observation or ObservationSpec()
        self.act = action or ActionSpec()
        if image_dtype not in ("float32", "uint8"):
            raise DatasetError(f"image_dtype must be 'float32' or 'uint8', got {image_dtype!r}")
        if action_pad not in ("zero", "repeat"):
            raise DatasetError(f"action_pad must be 'zero' or 'repeat', got {action_pad!r}")
        self.image_dtype, self.action_pad = image_dtype, action_pad
        self._check_compatible()
        st = self.store
        if episodes is None:
            episodes = range(st.num_episodes)
        self.episodes = [int(e) for e in episodes]
        for e in self.episodes:
            if not 0 <= e < st.num_episodes:
                raise DatasetError(f"{st.path}: episode {e} out of range (the dataset has {st.num_episodes} episodes)")
        if not self.episodes:
            raise DatasetError(f"{st.path}: no episodes selected")
        if verify:
            st.verify(silent_audio=silent_audio)

        # per-step low-dim arrays are small: read them once
        n = st.num_steps
        self._state = st.read_steps("state", 0, n)[:, : self.obs.state_dim]
        self._action = st.read_steps("action", 0, n)
        self._audio_index = st.read_steps("audio_index", 0, n)
        starts = np.concatenate([[0], st.episode_ends[:-1]])
        self._ep_start = starts
        self._ep_len = st.episode_ends - starts
        self._audio_start = np.concatenate([[0], st.audio_episode_ends[:-1]])
        self._audio_len = st.audio_episode_ends - self._audio_start
        self._items = np.concatenate([
            np.stack([np.full(self._ep_len[e] - h, e), np.arange(h, self._ep_len[e])], axis=1)
            for e in self.episodes for h in [self.held_steps(e)]
        ]).astype(np.int64)
        self._resampler = WindowResampler(st.audio_rate, self.obs.audio_rate)
        self._n_audio = self.obs.audio_samples
        # in memory: every frame read once, each episode's audio resampled once (equal to the per-window path)
        self.in_memory = bool(in_memory)
        self._frames = st.read_steps("image", 0, n) if self.in_memory else None
        self._audio_cache: dict[int, torch.Tensor] = {}
        self._history_steps = 0  # with an audio memory attached: the steps of history each item carries
        self._features: dict[int, torch.Tensor] = {}

    def held_steps(self, e: int) -> int:
        """How many of episode ``e``'s first steps the arm was held for (0 for an ordinary episode); always leaves at
        least the last step as a target."""
        held = self.store.episode_info(e).get("hold_steps", 0)
        if isinstance(held, bool) or not isinstance(held, (int, np.integer)) or held < 0:
            raise DatasetError(f"{self.store.path}: episode {e}'s info has hold_steps {held!r}; expected an int >= 0")
        return min(int(held), int(self._ep_len[e]) - 1)

    def attach_memory(self, memory: Any) -> None:
        """Give each item the history an audio memory (:class:`soundact.memory.base.AudioMemory`) is unrolled
        over (see the module docstring). The features of every selected episode are computed here, once, on the
        whole episode's audio at the policy's rate: small (4 numbers a step), and then DataLoader workers neither
        recompute them each epoch nor carry the memory's module."""
        with torch.no_grad():
            self._features = {e: self._compute_features(memory, e) for e in dict.fromkeys(self.episodes)}
        self._history_steps = int(memory.history_steps)

    def _compute_features(self, memory: Any, e: int) -> torch.Tensor:
        s0, T = int(self._ep_start[e]), int(self._ep_len[e])
        ends = torch.tensor([self._resampler.end_index(int(self._audio_index[s0 + t]) - int(self._audio_start[e]))
                             for t in range(T)])
        privileged = None
        if getattr(memory, "privileged", ()):  # an oracle's ground truth, from the episode's info
            info = self.store.episode_info(e)
            privileged = {name: info.get(name) for name in memory.privileged}
            try:
                memory.check_privileged(privileged)
            except ValueError as exc:
                raise DatasetError(f"{self.store.path}: episode {e}'s info: {exc}") from exc
        return memory.episode_features(self._whole_audio(e), ends, privileged).float().cpu()

    def _episode_features(self, e: int) -> torch.Tensor:
        return self._features[e]

    def _check_compatible(self) -> None:
        st, obs, act = self.store, self.obs, self.act
        p = st.path
        if st.num_episodes == 0:
            raise DatasetError(f"{p}: the dataset has no episodes")
        assert st.audio_channels is not None and st.state_dim is not None  # a store with episodes knows its shapes
        if st.audio_channels < obs.audio_channels:
            raise DatasetError(
                f"{p}: the spec asks for {obs.audio_channels} audio channels but the dataset has {st.audio_channels}"
            )
        if st.state_dim < obs.state_dim:
            raise DatasetError(f"{p}: the spec asks for state_dim {obs.state_dim} but the dataset's state has {st.state_dim} dims")
        if st.action_dim != act.dim:
            raise DatasetError(f"{p}: the spec's action dim is {act.dim} but the dataset's actions have {st.action_dim} dims")
        if abs(st.control_rate - obs.control_rate) > 1e-9:
            raise DatasetError(
                f"{p}: the dataset is at {st.control_rate} Hz control rate, the spec expects {obs.control_rate} Hz"
            )
        if st.audio_rate < obs.audio_rate:
            raise DatasetError(
                f"{p}: the dataset's audio is at {st.audio_rate} Hz; the spec's audio_rate {obs.audio_rate} Hz would need "
                "upsampling, which invents no information: record at a higher rate or lower the spec's audio_rate"
            )
        samples = obs.audio_rate * obs.audio_seconds
        if abs(samples - round(samples)) > 1e-6:
            raise DatasetError(
                f"spec: audio_seconds {obs.audio_seconds} at {obs.audio_rate} Hz is not a whole number of samples"
            )

    # -------------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._items)

    def lowdim_arrays(self) -> dict[str, np.ndarray]:
        """The selected episodes' state (as the spec sees it) and action: what a normaliser is fitted on."""
        rows = np.concatenate([np.arange(self._ep_start[e], self._ep_start[e] + self._ep_len[e]) for e in self.episodes])
        return {"state": self._state[rows], "action": self._action[rows]}

    def index(self, i: int) -> tuple[int, int]:
        """(episode, step within the episode) of item ``i``."""
        e, t = self._items[i]
        return int(e), int(t)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"item {i} out of range ({len(self)} items)")
        e, t = self._items[i]
        e, t = int(e), int(t)
        s0, T = int(self._ep_start[e]), int(self._ep_len[e])
        n_obs, h = self.obs.n_obs_steps, self.act.horizon

        obs_steps = np.clip(np.arange(t - n_obs + 1, t + 1), 0, T - 1)
        lo = int(obs_steps[0])
        if self._frames is not None:
            frames = self._frames[s0 + obs_steps]
        else:
            frames = self.store.read_steps("image", s0 + lo, s0 + t + 1)[obs_steps - lo]
        image = self._images(frames)
        state = torch.from_numpy(np.ascontiguousarray(self._state[s0 + obs_steps], dtype=np.float32))

        act_steps = np.arange(t, t + h)
        is_pad = act_steps >= T
        action = self._action[s0 + np.minimum(act_steps, T - 1)].astype(np.float32, copy=True)
        if self.action_pad == "zero":
            action[is_pad] = 0.0

        audio = self._audio_window(e, int(self._audio_index[s0 + t]) - int(self._audio_start[e]))
        item = {
            "image": image,
            "state": state,
            "audio": audio,
            "action": torch.from_numpy(action),
            "action_is_pad": torch.from_numpy(is_pad),
            "episode": torch.tensor(e),
            "step": torch.tensor(t),
        }
        if self._history_steps:
            item.update(self._history(e, t))
        return item

    def _history(self, e: int, t: int) -> dict[str, torch.Tensor]:
        h = self._history_steps
        s0 = int(self._ep_start[e])
        steps = np.arange(t - h + 1, t + 1)
        valid = steps >= 0
        k = np.clip(steps, 0, None)
        feats = self._episode_features(e)[torch.from_numpy(k)]
        feats[torch.from_numpy(~valid)] = 0.0
        states = torch.from_numpy(np.ascontiguousarray(self._state[s0 + k], dtype=np.float32))
        return {"history": feats, "history_state": states, "history_mask": torch.from_numpy(valid)}

    def _images(self, frames: np.ndarray) -> torch.Tensor:
        x = torch.from_numpy(np.ascontiguousarray(frames))  # [T, H, W, 3] uint8
        size = self.obs.image_size
        if self.image_dtype == "float32":
            # the same function the runner uses on the robot: training and deployment see identical frames
            return to_policy_images(x, size)
        x = x.permute(0, 3, 1, 2)
        if tuple(x.shape[-2:]) != (size, size):
            y = F.interpolate(x.float(), size=(size, size), mode="bilinear", antialias=True, align_corners=False)
            return y.round().clamp(0, 255).to(torch.uint8)
        return x

    def _whole_audio(self, e: int) -> torch.Tensor:
        """Episode ``e``'s whole audio at the policy's rate (kept in memory with ``in_memory``)."""
        whole = self._audio_cache.get(e)
        if whole is None:
            a0, n = int(self._audio_start[e]), int(self._audio_len[e])
            c = self.obs.audio_channels
            whole = self._resampler.span(lambda a, b: self.store.read_audio(a0 + a, a0 + b)[:c], n, 0,
                                         self._resampler.end_index(n))
            if self.in_memory:
                self._audio_cache[e] = whole
        return whole

    def _audio_window(self, e: int, end_local: int) -> torch.Tensor:
        a0, n = int(self._audio_start[e]), int(self._audio_len[e])
        c = self.obs.audio_channels
        rs = self._resampler
        j1 = rs.end_index(end_local)
        j0 = j1 - self._n_audio

        def read(a: int, b: int) -> np.ndarray:
            return self.store.read_audio(a0 + a, a0 + b)[:c]

        if not self.in_memory:
            return rs.span(read, n, j0, j1).contiguous()
        whole = self._whole_audio(e)
        out = torch.zeros((c, self._n_audio), dtype=torch.float32)
        lo, hi = max(j0, 0), min(j1, whole.shape[1])
        if hi > lo:
            out[:, lo - j0 : hi - j0] = whole[:, lo:hi]
        return out
