"""Tiny random policies (saved as checkpoints) and rig files for the robot kit's tests."""

from __future__ import annotations

import pytest
import torch
import yaml

from helpers import tiny_spec


def make_policy(down: bool = False):
    """A randomly initialised tiny policy; ``down``: its normaliser maps every output to a downward step."""
    from soundact.policy import SoundActPolicy

    torch.manual_seed(0)
    policy = SoundActPolicy(tiny_spec("ours"))
    if down:
        action = torch.stack([1e-4 * torch.randn(64), 1e-4 * torch.randn(64), -0.02 + 1e-3 * torch.rand(64)], 1)
    else:
        action = 0.01 * torch.randn(64, 3)
    policy.normalizer.fit({"state": torch.rand(64, 4), "action": action})
    return policy


@pytest.fixture
def tiny_policy():
    """``tiny_policy(down=False)``: see :func:`make_policy`."""
    return make_policy


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from soundact.checkpoint import save_policy

    return save_policy(tmp_path_factory.mktemp("ckpt") / "model.safetensors", make_policy())


@pytest.fixture
def write_rig(tmp_path):
    def write(data: dict, name: str = "rig.yaml"):
        p = tmp_path / name
        p.write_text(yaml.safe_dump(data))
        return p

    return write
