"""Binaural-cue audio encoders for soundact, published through the ``soundact.audio_encoders`` entry points.

- ``binaural_cues`` (:class:`BinauralCuesEncoder`): interaural level and phase differences per STFT bin, plus
  the mean log-magnitude, as a 4-channel image -> ResNet-18 -> MLP.
- ``gcc_phat`` (:class:`GccPhatEncoder`): frame-wise GCC-PHAT cross-correlation over the physically possible
  lags, as a 1-channel [frames, lags] image -> ResNet-18 -> MLP. :func:`gcc_phat` is usable on its own.
"""

from __future__ import annotations

import importlib
from typing import Any

# The encoders import torch; the names below load their module on first use (PEP 562), so importing
# soundact_binaural.params (what spec validation reads) does not import torch through this package.
_WHERE = {
    "BinauralCues": "cues",
    "BinauralCuesEncoder": "cues",
    "GccPhat": "gcc",
    "GccPhatEncoder": "gcc",
    "default_max_lag": "gcc",
    "gcc_lags": "gcc",
    "gcc_phat": "gcc",
    "BinauralCuesParams": "params",
    "GccPhatParams": "params",
}
__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
