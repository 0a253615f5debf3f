"""``bearing_latch``: a classical direction-of-arrival estimate, latched while the source is heard.

While a step's band level is above ``threshold_db`` the memory updates its estimate of where the sound came from:
the inter-channel level difference and the GCC-PHAT delay (smoothed with weight ``smoothing``), their coherence,
the level, and the arm's position at that moment. When the sound is gone it keeps them, and counts the time since.
What it tells the policy is expressed in the world frame with the arm's own motion: the latched direction cues, and
where the arm was when it last heard the source relative to where it is now, so the estimate stays right while the
arm moves after the sound has stopped. Nothing in it is learned but the projection to the fusion's width.

The direction cues are those of the microphones' frame; the simulator's arm only translates, so that frame is the
world's up to a fixed rotation. An arm that turns its wrist after the sound stops would need the rotation too.
"""

from __future__ import annotations

import torch

from .base import AudioMemory
from .features import ILD, LAG, LEVEL, PEAK
from .params import BearingLatchParams

# state layout
HEARD, S_ILD, S_LAG, S_PEAK, S_LEVEL, ORIGIN, AGE = 0, 1, 2, 3, 4, slice(5, 8), 8


class BearingLatchMemory(AudioMemory):
    """Latches the heard direction (ILD, GCC-PHAT delay) and where the arm was, and keeps them after the sound stops."""

    Params = BearingLatchParams
    state_dim = 9
    summary_dim = 9

    def step(self, state: torch.Tensor, features: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        p: BearingLatchParams = self.params  # type: ignore[assignment]
        active = (features[:, LEVEL] * 60.0 > p.threshold_db)[:, None]
        heard = state[:, HEARD:HEARD + 1] > 0
        w = torch.where(heard, torch.full_like(state[:, :1], p.smoothing), torch.ones_like(state[:, :1]))
        cues = features[:, [ILD, LAG, PEAK, LEVEL]]
        latched = (1 - w) * state[:, S_ILD:S_LEVEL + 1] + w * cues
        on = torch.cat([torch.ones_like(state[:, :1]), latched, pose[:, :3].to(state.dtype),
                        torch.zeros_like(state[:, :1])], dim=1)
        off = torch.cat([state[:, :AGE], state[:, AGE:] + 1.0], dim=1)
        return torch.where(active, on, off)

    def summary(self, state: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        p: BearingLatchParams = self.params  # type: ignore[assignment]
        heard = state[:, HEARD:HEARD + 1]
        offset = (state[:, ORIGIN] - pose[:, :3].to(state.dtype)) * heard  # where it was heard from, seen from here
        age = (state[:, AGE:] / (p.horizon_s * self.control_rate)).clamp(max=1.0)
        return torch.cat([heard, state[:, S_ILD:S_LEVEL + 1], offset * 5.0, age], dim=1)  # offsets in units of 20 cm
