"""The interface every audio memory implements.

A memory sits between the encoders and the fusion and carries a state from one control step to the next. It is fed,
at every control step, the per-step spatial features of the newest stereo frame (:mod:`.features`) and the arm's
position (the state's first three values), and it adds ``n_tokens`` tokens (modality id 2) to the fusion's input.

Its state is one tensor ``[B, state_dim]``, so a runner can carry it, copy it into a background chunk's snapshot and
reset it per episode without knowing what it holds. Two ways through it, which must agree (a test checks):
- :meth:`step` once per control step (the runner, on a robot or in the simulator);
- :meth:`scan` over many steps at once: in training, each window's last ``history_steps`` steps of features (from
  the episode's start where it is shorter; gradients flow through the whole unroll, i.e. back-propagation through
  ``history_steps`` steps); in a runner, the steps since the state was last read.
Built as ``cls(params, width=..., sample_rate=..., state_dim=..., audio_channels=..., control_rate=...,
audio_seconds=...)``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .features import N_FEATURES, episode_features, frame_samples, spatial_features
from .params import MemoryParams

POSE_DIMS = 3  # the state's first three values: the end effector's position (m), as the simulator and synchroniser write it


class AudioMemory(nn.Module):
    Params: type[MemoryParams] = MemoryParams
    n_tokens: int = 1
    state_dim: int
    summary_dim: int
    n_features: int = N_FEATURES  # the width of each step's features
    # privileged values the memory reads besides the audio (simulation only: an oracle's ground truth), by name;
    # training gives them from each episode's info, the runner from ``reset(privileged=...)``
    privileged: tuple[str, ...] = ()

    def __init__(self, params: MemoryParams, *, width: int, sample_rate: int, state_dim: int, audio_channels: int,
                 control_rate: float, audio_seconds: float | None = None):
        super().__init__()
        if audio_channels < 2:
            raise ValueError(f"an audio memory needs stereo audio (observation.audio_channels >= 2), got {audio_channels}: "
                             "its features are inter-channel level and time differences")
        if state_dim < POSE_DIMS:
            raise ValueError(f"an audio memory needs the arm's position as the state's first {POSE_DIMS} values "
                             f"(observation.state_dim >= {POSE_DIMS}), got {state_dim}")
        lo, hi = params.band_hz
        if hi > sample_rate / 2:
            raise ValueError(f"band_hz {params.band_hz} reaches past the Nyquist frequency of the policy's audio "
                             f"({sample_rate / 2:g} Hz)")
        if audio_seconds is not None and params.frame_s > audio_seconds - 0.05:
            raise ValueError(f"frame_s {params.frame_s} s does not fit in the policy's {audio_seconds} s audio window "
                             "with the resampler's context (0.05 s): the runner takes each frame from that window")
        self.params = params
        self.width, self.sample_rate, self.control_rate = width, int(sample_rate), float(control_rate)
        self.frame = frame_samples(params.frame_s, self.sample_rate)
        self.history_steps = params.history_steps
        self.project = nn.Sequential(nn.Linear(self.summary_dim, width), nn.Mish(), nn.Linear(width, width))

    # -- features (the same function for training and the runner) -------------------------------------------------
    def step_features(self, frames: torch.Tensor, privileged: dict | None = None) -> torch.Tensor:
        """``frames`` [B, 2, frame] at the policy's rate -> features [B, n_features]; ``privileged``: the values
        :attr:`privileged` names (ignored by a memory that names none)."""
        return spatial_features(frames, self.sample_rate, self.params.band_hz, self.params.max_lag_s)

    def episode_features(self, audio: torch.Tensor, ends: torch.Tensor, privileged: dict | None = None) -> torch.Tensor:
        """Every step of an episode: ``audio`` [C, n] at the policy's rate, ``ends`` [T] where each step's audio
        ends -> [T, n_features]; ``privileged`` as for :meth:`step_features`, from the episode's info."""
        return episode_features(audio, ends, self.sample_rate, self.frame, self.params.band_hz, self.params.max_lag_s)

    def check_privileged(self, privileged: dict | None) -> list[float]:
        """The one privileged value this memory reads (an (x, y) pair), or a clear error saying where it comes from."""
        (name,) = self.privileged
        value = (privileged or {}).get(name)
        try:
            xy = [] if isinstance(value, (str, bytes)) else [float(v) for v in value]  # type: ignore[union-attr]
        except (TypeError, ValueError):
            xy = []
        if len(xy) != 2 or not all(math.isfinite(v) for v in xy):
            raise ValueError(
                f"the {type(self).__name__} memory reads the simulator's {name!r} (an (x, y) pair in metres), "
                f"privileged information only a simulation has; got {value!r}. Training reads it from each "
                f"episode's info (datasets collected by `soundact sim collect` have it); a runner needs "
                f"reset(privileged={{{name!r}: (x, y)}}), which `soundact eval` gives. On a robot there is none."
            )
        return xy

    # -- the state ------------------------------------------------------------------------------------------------
    def initial_state(self, batch: int, device: torch.device | str = "cpu") -> torch.Tensor:
        return torch.zeros(batch, self.state_dim, device=device)

    def step(self, state: torch.Tensor, features: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:  # pragma: no cover
        raise NotImplementedError

    def scan(self, features: torch.Tensor, poses: torch.Tensor, mask: torch.Tensor,
             state: torch.Tensor | None = None) -> torch.Tensor:
        """The state after ``features`` [B, H, F] and ``poses`` [B, H, 3], from ``state`` (the initial one if
        None); steps where ``mask`` [B, H] is False (before the episode's start) leave it unchanged. One step at a
        time here; a memory whose update has a closed form over many steps may override it (it must agree with
        :meth:`step`: a test checks every built-in)."""
        if state is None:
            state = self.initial_state(features.shape[0], features.device)
        for k in range(features.shape[1]):
            new = self.step(state, features[:, k], poses[:, k])
            state = torch.where(mask[:, k, None], new, state)
        return state

    def summary(self, state: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:  # pragma: no cover
        """What the memory tells the policy, [B, summary_dim], given the arm's current position ``pose`` [B, 3]."""
        raise NotImplementedError

    def forward(self, state: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """The memory's tokens for the fusion, [B, n_tokens, width]; in training, ``token_dropout`` of the windows
        get a zero token (drawn from torch's global generator, which the trainer seeds and checkpoints)."""
        tokens = self.project(self.summary(state, pose))[:, None]
        p = self.params.token_dropout
        if self.training and p > 0:
            keep = torch.rand(tokens.shape[0], 1, 1, device=tokens.device) >= p
            tokens = tokens * keep.to(tokens.dtype)
        return tokens


__all__ = ["N_FEATURES", "POSE_DIMS", "AudioMemory"]
