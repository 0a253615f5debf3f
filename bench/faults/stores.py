"""Small valid stores the cases damage: built once per round, copied per case."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from soundact.data.store import EpisodeStore

RATE, CONTROL = 16000, 20.0
PER_STEP = int(RATE / CONTROL)


def make_store(path: Path, lengths: list[int], seed: int, image: int = 24, info: bool = True) -> Path:
    """A store whose action follows the louder channel (so a tiny policy has something to learn)."""
    rng = np.random.default_rng(seed)
    store = EpisodeStore.create(path, {"control_rate": CONTROL, "audio_rate": RATE, "source": "fault-round"})
    for e, t in enumerate(lengths):
        side = 1.0 if e % 2 else -1.0
        n = t * PER_STEP
        tone = np.sin(2 * np.pi * 1000 * np.arange(n) / RATE).astype(np.float32)
        gains = (0.8, 0.2) if side < 0 else (0.2, 0.8)
        audio = np.stack([gains[0] * tone, gains[1] * tone]) + 0.01 * rng.standard_normal((2, n)).astype(np.float32)
        store.append_episode(image=rng.integers(0, 255, (t, image, image, 3), dtype=np.uint8),
                             state=rng.standard_normal((t, 4)).astype(np.float32),
                             action=np.tile([[0.0, 0.02 * side, 0.0]], (t, 1)).astype(np.float32)
                             + 0.001 * rng.standard_normal((t, 3)).astype(np.float32),
                             timestamp=np.arange(t) / CONTROL,
                             audio=audio.astype(np.float32),
                             audio_index=(np.arange(t) + 1) * PER_STEP,
                             info={"side": "left" if side < 0 else "right"} if info else None)
    return path


class Pristine:
    """The round's valid stores, built lazily in ``root`` and copied into each case's folder."""

    def __init__(self, root: Path):
        self.root = root
        self._built: dict[str, Path] = {}

    def get(self, kind: str) -> Path:
        if kind not in self._built:
            path = self.root / f"{kind}.zarr"
            if kind == "small":  # one chunk per array: what most damage is tried on
                make_store(path, [12, 14, 12], seed=1)
            elif kind == "long":  # several chunks per array (1024 steps, 65536 samples each): swaps, deletions
                make_store(path, [700, 750, 700], seed=2, image=8)
            else:
                raise KeyError(kind)
            self._built[kind] = path
        return self._built[kind]

    def copy(self, kind: str, folder: Path, name: str = "ds.zarr") -> Path:
        dest = folder / name
        shutil.copytree(self.get(kind), dest)
        return dest


def user_folder(path: Path, files: list[str]) -> Path:
    """A folder of the user's own files (each holding a line naming it): what no command may change."""
    path.mkdir()
    for name in files:
        (path / name).write_text(f"the user's own {name}\n")
    return path
