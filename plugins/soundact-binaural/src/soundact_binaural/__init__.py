"""Binaural-cue audio encoders for soundact, published through the ``soundact.audio_encoders`` entry points.

- ``binaural_cues`` (:class:`BinauralCuesEncoder`): interaural level and phase differences per STFT bin, plus
  the mean log-magnitude, as a 4-channel image -> ResNet-18 -> MLP.
- ``gcc_phat`` (:class:`GccPhatEncoder`): frame-wise GCC-PHAT cross-correlation over the physically possible
  lags, as a 1-channel [frames, lags] image -> ResNet-18 -> MLP. :func:`gcc_phat` is usable on its own.
"""

from .cues import BinauralCues, BinauralCuesEncoder, BinauralCuesParams
from .gcc import GccPhat, GccPhatEncoder, GccPhatParams, default_max_lag, gcc_lags, gcc_phat

__all__ = [
    "BinauralCues",
    "BinauralCuesEncoder",
    "BinauralCuesParams",
    "GccPhat",
    "GccPhatEncoder",
    "GccPhatParams",
    "default_max_lag",
    "gcc_lags",
    "gcc_phat",
]
