"""Checks shared by both encoders: the messages name the spec field a user has to change."""

from __future__ import annotations

import torch


def require_stereo(component: str, channels: int) -> None:
    # both representations compare the two microphones; with any other count there is no pair to compare
    if channels != 2:
        raise ValueError(
            f"{component} needs 2 audio channels (left, right), the spec's observation.audio_channels is {channels}"
        )


def require_samples(component: str, num_samples: int, needed: int, what: str) -> None:
    if num_samples < needed:
        raise ValueError(
            f"{component} needs at least {needed} samples per window ({what}), but observation.audio_rate x "
            f"observation.audio_seconds gives {num_samples}"
        )


def check_batch(component: str, audio: torch.Tensor) -> None:
    # the policy checks observations against the spec; this covers the encoder used on its own
    if audio.dim() != 3 or audio.shape[1] != 2:
        raise ValueError(f"{component} expects audio [batch, 2 channels, samples], got {list(audio.shape)}")
