"""Fixtures for the plugin's tests: small (CPU-sized) encoders and stereo noise with a known delay.

Helpers are fixtures rather than an importable module, so the tests run the same under pytest's default
import mode (``pytest plugins/soundact-binaural``) and soundact's ``--import-mode=importlib`` (``./dev test``).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

# the machine the tests run on is shared; one thread keeps them predictable
torch.set_num_threads(int(os.environ.get("SOUNDACT_TEST_THREADS", "1")))

RATE = 16000
SMALL = {"backbone": {"channels": [8, 16, 32, 64]}, "mlp_hidden": 32}
PLUGIN_ROOT = Path(__file__).resolve().parents[1]


def _delayed_pair(delay: int, num_samples: int, batch: int = 2, seed: int = 0) -> torch.Tensor:
    """White noise on both channels with ``right(t) = left(t - delay)``: [batch, 2, num_samples]."""
    g = torch.Generator().manual_seed(seed)
    pad = abs(delay) + 1
    x = torch.randn(batch, num_samples + 2 * pad, generator=g) * 0.1
    left = x[:, pad : pad + num_samples]
    right = x[:, pad - delay : pad - delay + num_samples]
    return torch.stack([left, right], dim=1)


def _build(cls, *, channels: int = 2, num_samples: int = RATE, out_dim: int = 16, **params):
    """An encoder at 16 kHz with small backbones; ``params`` override the small defaults."""
    return cls(cls.Params.model_validate({**SMALL, **params}), out_dim=out_dim, sample_rate=RATE,
               num_samples=num_samples, channels=channels)


@pytest.fixture
def delayed_pair():
    return _delayed_pair


@pytest.fixture
def build():
    return _build


@pytest.fixture(scope="session")
def plugin_root() -> Path:
    return PLUGIN_ROOT


@pytest.fixture(scope="session")
def soundact_root() -> Path:
    """The soundact checkout this example lives in (its specs/ and specs/profiles/cpu.yaml are used)."""
    root = PLUGIN_ROOT.parents[1]
    missing = [p for p in ("specs/ours.yaml", "specs/profiles/cpu.yaml") if not (root / p).is_file()]
    assert not missing, f"these tests use the soundact checkout's specs; not found under {root}: {missing}"
    return root
