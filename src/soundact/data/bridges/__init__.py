"""Bridges between the soundact episode store and other projects' dataset layouts.

- :mod:`.lerobot`: import a LeRobotDataset (v3.0 layout) with per-episode WAV side files; export the store to that
  layout, audio as per-episode WAV files named in ``meta/info.json``.
- :mod:`.diffusion_policy`: export to Diffusion Policy's zarr (v2) replay buffer, audio in ManiWAV's per-step blocks.

The formats are read and written with pyarrow, PyAV and zarr directly (``pip install 'soundact[bridges]'``); the
``lerobot`` package is not needed. Importing this package loads none of them.
"""

from __future__ import annotations

from ...staging import staged_folder
from ..store import DatasetError

__all__ = ["BridgeError", "export_diffusion_policy", "export_lerobot", "import_lerobot", "staged_folder"]


class BridgeError(DatasetError):
    """A foreign dataset that cannot be read or written as asked; the message names the file and the field."""


def __getattr__(name: str):
    if name in ("export_lerobot", "import_lerobot"):
        from . import lerobot

        return getattr(lerobot, name)
    if name == "export_diffusion_policy":
        from .diffusion_policy import export_diffusion_policy

        return export_diffusion_policy
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
