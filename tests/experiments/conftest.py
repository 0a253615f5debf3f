"""The toy matrix the executor tests share: a 4-episode simulated dataset and the matrix's arguments."""

from __future__ import annotations

import pytest

from helpers import CPU_PROFILE, SPECS, TINY
from soundact.experiments.ablate import Row

ROWS = [Row("1 test", "Audio-Only", "audio_only", "in_distribution", None),
        Row("1 test", "Vision-Only", "vision_only", "in_distribution", None)]


@pytest.fixture(scope="module")
def sim_data(tmp_path_factory):
    from soundact.sim.collect import collect

    path = tmp_path_factory.mktemp("sim") / "demos.zarr"
    collect(path, 4, image_size=32, seed=0, progress=False)
    return path


@pytest.fixture(scope="session")
def matrix_kwargs():
    """``matrix_kwargs()``: run_matrix's arguments for the toy matrix (two rows, two seeds, a few steps)."""
    return lambda: dict(specs_dir=SPECS, profile=CPU_PROFILE, overlay=TINY, seeds=(0, 1), rows=ROWS, max_steps=2,
                        max_episodes=1, max_episode_steps=6, fresh_episodes=1, progress=False)
