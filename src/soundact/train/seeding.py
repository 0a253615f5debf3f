"""Seeds and random states of a training run: what makes a resumed run draw what an uninterrupted one draws.

Every generator a step can draw from (Python's, NumPy's, torch's CPU and CUDA generators; the augmentations and
the diffusion noise use them) is saved with each checkpoint by :func:`rng_state` and restored by
:func:`set_rng_state`. DataLoader workers never draw from the global generators: :class:`EpochItems` seeds each
item from (seed, epoch, position), so an item is the same whichever worker makes it and wherever a resumed
loader starts.
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset, get_worker_info


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


def mix_seed(*parts: int) -> int:
    """A 63-bit seed from a few ints (splitmix64 steps): nearby inputs give unrelated seeds."""
    x = 0x9E3779B97F4A7C15
    for p in parts:
        x = (x ^ (int(p) & 0xFFFFFFFFFFFFFFFF)) * 0xBF58476D1CE4E5B9 & 0xFFFFFFFFFFFFFFFF
        x = (x ^ (x >> 31)) * 0x94D049BB133111EB & 0xFFFFFFFFFFFFFFFF
    return x >> 1


def rng_state(device: torch.device) -> dict[str, Any]:
    """Every generator a training step can draw from, as tensors and plain data (``weights_only`` loads it)."""
    version, internal, gauss = random.getstate()
    np_state = np.random.get_state(legacy=False)
    state: dict[str, Any] = {
        "python": [version, list(internal), gauss],
        "numpy": {"bit_generator": np_state["bit_generator"], "key": torch.from_numpy(np_state["state"]["key"].astype(np.int64)),
                  "pos": int(np_state["state"]["pos"]), "has_gauss": int(np_state["has_gauss"]),
                  "gauss": float(np_state["gauss"])},
        "torch": torch.get_rng_state(),
    }
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def set_rng_state(state: dict[str, Any], device: torch.device) -> None:
    """Restore what :func:`rng_state` saved (a state from an older run may hold only ``torch``)."""
    if "python" in state:
        version, internal, gauss = state["python"]
        random.setstate((int(version), tuple(int(x) for x in internal), gauss))
    if "numpy" in state:
        s = state["numpy"]
        np.random.set_state({"bit_generator": s["bit_generator"],
                             "state": {"key": s["key"].numpy().astype(np.uint32), "pos": int(s["pos"])},
                             "has_gauss": int(s["has_gauss"]), "gauss": float(s["gauss"])})
    torch.set_rng_state(state["torch"])
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


class EpochItems(Dataset):
    """One epoch's items for this process, in order. In a DataLoader worker each item first seeds torch,
    NumPy and Python from (seed, epoch, position), so anything an item draws is the same whichever worker
    makes it and wherever a resumed run's loader starts. In the main process nothing is reseeded: there the
    items draw from the global generators, whose states the checkpoints hold."""

    def __init__(self, dataset: Dataset, indices: list[int], seed: int, epoch: int, offset: int):
        self.dataset, self.indices = dataset, indices
        self.seed, self.epoch, self.offset = seed, epoch, offset

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> Any:
        if get_worker_info() is not None:
            s = mix_seed(self.seed, self.epoch, self.offset + i)
            torch.manual_seed(s)
            np.random.seed(s % (2**32))
            random.seed(s)
        return self.dataset[self.indices[i]]
