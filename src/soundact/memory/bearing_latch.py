"""``bearing_latch``: a classical direction-of-arrival estimate, latched while the source is heard.

Every step whose band level is above ``threshold_db`` adds its cues to the estimate of where the sound came from:
the inter-channel level difference (ILD), the GCC-PHAT delay, their coherence, the level, and where the arm was at
that moment. Each step counts with its band power above the threshold times its coherence, so the direct sound's
loud, coherent frames decide the estimate and the room's reverberant tail, 20-30 dB quieter and diffuse, barely
moves it. (Smoothing towards the newest heard steps would latch the tail: the last steps above the threshold.)
Older steps lose weight with a half-life of ``half_life_s``, against newer ones only: silence alone changes
nothing. When the sound is gone the memory keeps the estimate and counts the time since.

What it tells the policy is expressed in the world frame with the arm's own motion: the latched cues, and where
the arm was when it heard the source relative to where it is now, so the estimate stays right while the arm moves
after the sound has stopped. Nothing in it is learned but the projection to the fusion's width.

The direction cues are those of the microphones' frame; the simulator's arm only translates, so that frame is the
world's up to a fixed rotation. An arm that turns its wrist after the sound stops would need the rotation too.
"""

from __future__ import annotations

import math

import torch

from .base import AudioMemory
from .features import ILD, LAG, LEVEL, PEAK
from .params import BearingLatchParams

# state layout: the total weight, then weighted sums of the cues and of the arm's position, then the age
WEIGHT, S_ILD, S_LAG, S_PEAK, S_LEVEL, ORIGIN, AGE = 0, 1, 2, 3, 4, slice(5, 8), 8
CUES = slice(S_ILD, S_LEVEL + 1)
MAX_WEIGHT_DB = 60.0  # a step's weight is capped at this far above the threshold: fp32 sums stay exact enough


class BearingLatchMemory(AudioMemory):
    """Latches the heard direction (ILD, GCC-PHAT delay) and where the arm was, and keeps them after the sound stops."""

    Params = BearingLatchParams
    state_dim = 9
    summary_dim = 9

    def step(self, state: torch.Tensor, features: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        p: BearingLatchParams = self.params  # type: ignore[assignment]
        above_db = features[:, LEVEL:LEVEL + 1] * 60.0 - p.threshold_db
        active = above_db > 0
        weight = torch.pow(10.0, above_db.clamp(max=MAX_WEIGHT_DB) / 10.0) * features[:, PEAK:PEAK + 1].clamp(min=0.05)
        weight = torch.where(active, weight, torch.zeros_like(weight))
        decay = math.pow(0.5, 1.0 / (p.half_life_s * self.control_rate))
        cues = features[:, [ILD, LAG, PEAK, LEVEL]]
        sums = torch.cat([state[:, :1], state[:, CUES], state[:, ORIGIN]], dim=1)
        fresh = torch.cat([torch.ones_like(weight), cues, pose[:, :3].to(state.dtype)], dim=1) * weight
        updated = torch.where(active, sums * decay + fresh, sums)
        age = torch.where(active, torch.zeros_like(weight), state[:, AGE:] + 1.0)
        return torch.cat([updated, age], dim=1)

    def scan(self, features: torch.Tensor, poses: torch.Tensor, mask: torch.Tensor,
             state: torch.Tensor | None = None) -> torch.Tensor:
        """:meth:`step` over ``H`` steps in closed form: the update is linear, so a heard step's contribution is its
        fresh sums times the decay once per heard step after it. About 30 tensor operations for any ``H`` instead
        of 10 per step (training unrolls 200 steps per window; a runner, a chunk's steps)."""
        p: BearingLatchParams = self.params  # type: ignore[assignment]
        if state is None:
            state = self.initial_state(features.shape[0], features.device)
        above_db = features[..., LEVEL] * 60.0 - p.threshold_db  # [B, H]
        active = (above_db > 0) & mask
        weight = torch.pow(10.0, above_db.clamp(max=MAX_WEIGHT_DB) / 10.0) * features[..., PEAK].clamp(min=0.05)
        weight = torch.where(active, weight, torch.zeros_like(weight))
        decay = math.pow(0.5, 1.0 / (p.half_life_s * self.control_rate))
        heard = active.to(state.dtype)
        n_heard = heard.sum(1, keepdim=True)  # [B, 1]
        heard_after = n_heard - heard.cumsum(1)  # heard steps strictly after each step
        heard_from_here = heard_after + heard  # heard steps at or after each step
        cues = features[..., [ILD, LAG, PEAK, LEVEL]].to(state.dtype)
        fresh = torch.cat([torch.ones_like(cues[..., :1]), cues, poses[..., :3].to(state.dtype)], dim=-1)
        fresh = torch.where(active[..., None], fresh * (weight.to(state.dtype) * torch.pow(decay, heard_after))[..., None],
                            torch.zeros_like(fresh))  # a step not heard adds nothing, whatever its values
        sums = torch.cat([state[:, :1], state[:, CUES], state[:, ORIGIN]], dim=1)
        sums = sums * torch.pow(decay, n_heard) + fresh.sum(1)
        # the age: the steps taken since the last heard one (or since the state's, plus its age, if none was heard)
        since = (mask & (heard_from_here == 0)).to(state.dtype).sum(1, keepdim=True)
        age = since + torch.where(n_heard > 0, torch.zeros_like(since), state[:, AGE:])
        return torch.cat([sums, age], dim=1)

    def estimate(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(heard [B, 1] in {0, 1}, the weighted mean cues [B, 4] (ILD, delay, coherence, level), the weighted mean
        position the arm heard them from [B, 3]); zeros where nothing was heard."""
        total = state[:, WEIGHT:WEIGHT + 1]
        heard = (total > 0).to(state.dtype)
        scale = heard / total.clamp(min=1e-30)
        return heard, state[:, CUES] * scale, state[:, ORIGIN] * scale

    def summary(self, state: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        p: BearingLatchParams = self.params  # type: ignore[assignment]
        heard, cues, origin = self.estimate(state)
        offset = (origin - pose[:, :3].to(state.dtype)) * heard  # where it was heard from, seen from here
        age = (state[:, AGE:] / (p.horizon_s * self.control_rate)).clamp(max=1.0)
        return torch.cat([heard, cues, offset * 5.0, age], dim=1)  # offsets in units of 20 cm
