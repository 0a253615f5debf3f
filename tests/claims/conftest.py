"""The claims suite's simulated demonstrations, collected once per session (about half a minute here).

Every test module here marks its tests ``claims`` (``pytestmark``) (``pytest -m claims``; ``soundact ablate --claims``).
"""

from __future__ import annotations

import pytest

TRAIN_EPISODES, TRAIN_SEED = 40, 0
HELDOUT_EPISODES, HELDOUT_SEED = 20, 500  # scenario seeds 500-519: none of them in training
IMAGE_SIZE = 32  # the tiny profile's


@pytest.fixture(scope="session")
def demos(tmp_path_factory):
    """(train, held-out) episode stores of the simulated in-distribution task, 32 px."""
    from soundact.data.store import EpisodeStore
    from soundact.sim.collect import collect

    root = tmp_path_factory.mktemp("claims")
    collect(root / "train.zarr", TRAIN_EPISODES, image_size=IMAGE_SIZE, seed=TRAIN_SEED, progress=False)
    collect(root / "heldout.zarr", HELDOUT_EPISODES, image_size=IMAGE_SIZE, seed=HELDOUT_SEED, progress=False)
    return EpisodeStore.open(root / "train.zarr"), EpisodeStore.open(root / "heldout.zarr")
