"""Tiny random policies and observations for the runtime tests."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers import tiny_spec


def _make_policy(name: str = "ours"):
    from soundact.policy import SoundActPolicy

    torch.manual_seed(0)
    policy = SoundActPolicy(tiny_spec(name))
    policy.normalizer.fit({"state": torch.randn(32, 4), "action": 0.01 * torch.randn(32, 3)})
    return policy


def _make_obs(step: int, image_size: int = 40) -> dict:
    rng = np.random.default_rng(step)
    return {"image": rng.integers(0, 255, (image_size, image_size, 3), dtype=np.uint8),
            "state": rng.standard_normal(4).astype(np.float32),
            "audio": 0.1 * rng.standard_normal((2, 2400)).astype(np.float32)}


@pytest.fixture
def make_policy():
    """``make_policy(spec_name="ours")``: a randomly initialised tiny policy with a fitted normaliser."""
    return _make_policy


@pytest.fixture
def make_obs():
    """``make_obs(step)``: a valid observation (40x40 image, state [4], 50 ms of 48 kHz stereo), seeded by step."""
    return _make_obs
