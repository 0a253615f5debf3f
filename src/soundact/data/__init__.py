"""Datasets: the on-disk episode store, the real-recording synchroniser and training windows.

``store`` needs only numpy and zarr; ``sync`` and ``windows`` pull in torch, so they load on first use.
"""

from .store import DatasetError, Episode, EpisodeStore

__all__ = ["DatasetError", "Episode", "EpisodeStore", "ObservationWindows", "synchronize", "SyncConfig"]


def __getattr__(name: str):
    if name == "ObservationWindows":
        from .windows import ObservationWindows

        return ObservationWindows
    if name in ("synchronize", "SyncConfig", "Stream", "AudioBlocks", "SyncError"):
        from . import sync

        return getattr(sync, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
