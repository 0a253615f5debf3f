"""``oracle_latch``: the upper bound of an audio memory, for simulation only. While the source is heard it latches
where the source truly is, read from the simulator (privileged information no microphone gives), and afterwards it
tells the policy that position relative to the arm, exactly.

It answers one question of the memory settings: when a policy with a memory fails, is its estimate of where the
sound came from to blame, or what the policy does with one? A policy that fails with this memory too fails at the
second. Nothing in it is learned but the projection to the fusion's width.

``cue = "position"`` (the default) tells the source's position relative to the arm: direction and distance,
more than any pair of microphones can give (they say nothing of depth; docs/simulator.md). ``cue = "bearing"``
tells only the true direction from where the arm last heard the source, and that place relative to the arm: a
direction finder that also knows front from back and up from down. ``cue = "lateral"`` tells only what a perfect
pair of microphones along the world y axis could measure from where the arm last heard the source: the cosine of
the angle between that axis and the ray to the source (the time difference of arrival, exactly, in 3-D). It is the
upper bound of any two-microphone direction finder heard from one place (``bearing_latch`` estimates it from the
ILD and the delay): a cone around the axis, no distance, no front/back.

When the source counts as heard is decided as :mod:`.bearing_latch` decides it, from the band level of the stereo
frame, so the oracle knows no more than a perfect listener: before the sound starts it knows nothing.

The privileged value is ``clock_xy``, the source's (x, y) in the world frame (m): from each training episode's
info (the simulator's collector writes it), and in the runner from ``PolicyRunner.reset(privileged=...)``, which
``soundact eval`` fills from the scenario. On a robot there is no such value, and the runner refuses the policy.
"""

from __future__ import annotations

import torch

from .base import AudioMemory
from .features import LEVEL, N_FEATURES
from .params import OracleLatchParams

# state layout: heard (0/1), the latched source position (x, y), where the arm last heard it (x, y), the lateral
# cosine from there (cue "lateral"), the age
HEARD, SOURCE, ORIGIN, LATERAL, AGE = 0, slice(1, 3), slice(3, 5), 5, 6
XY = slice(N_FEATURES, N_FEATURES + 2)  # where the features carry the privileged source position


class OracleLatchMemory(AudioMemory):
    """Latches the true source position while the source is heard (simulation only; see the module docstring)."""

    Params = OracleLatchParams
    state_dim = 7
    n_features = N_FEATURES + 2
    privileged = ("clock_xy",)

    @property
    def summary_dim(self) -> int:  # type: ignore[override]
        return {"position": 4, "bearing": 6, "lateral": 5}[self.params.cue]  # type: ignore[attr-defined]

    def step_features(self, frames: torch.Tensor, privileged: dict | None = None) -> torch.Tensor:
        return self._with_source(super().step_features(frames), privileged)

    def episode_features(self, audio: torch.Tensor, ends: torch.Tensor, privileged: dict | None = None) -> torch.Tensor:
        return self._with_source(super().episode_features(audio, ends), privileged)

    def _with_source(self, features: torch.Tensor, privileged: dict | None) -> torch.Tensor:
        xy = self.check_privileged(privileged)
        source = torch.as_tensor(xy, dtype=features.dtype, device=features.device).expand(*features.shape[:-1], 2)
        return torch.cat([features, source], dim=-1)

    def step(self, state: torch.Tensor, features: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        p: OracleLatchParams = self.params  # type: ignore[assignment]
        active = features[:, LEVEL:LEVEL + 1] * 60.0 - p.threshold_db > 0
        heard = torch.where(active, torch.ones_like(state[:, HEARD:HEARD + 1]), state[:, HEARD:HEARD + 1])
        source = torch.where(active, features[:, XY].to(state.dtype), state[:, SOURCE])
        origin = torch.where(active, pose[:, :2].to(state.dtype), state[:, ORIGIN])
        lateral = torch.where(active, self._lateral_cosine(features[:, XY].to(state.dtype), pose.to(state.dtype)),
                              state[:, LATERAL:LATERAL + 1])
        age = torch.where(active, torch.zeros_like(heard), state[:, AGE:] + 1.0)
        return torch.cat([heard, source, origin, lateral, age], dim=1)

    def scan(self, features: torch.Tensor, poses: torch.Tensor, mask: torch.Tensor,
             state: torch.Tensor | None = None) -> torch.Tensor:
        """:meth:`step` over ``H`` steps in closed form: the state is that of the last heard step, or the given
        one aged by the steps taken if none was heard."""
        if state is None:
            state = self.initial_state(features.shape[0], features.device)
        p: OracleLatchParams = self.params  # type: ignore[assignment]
        active = (features[..., LEVEL] * 60.0 - p.threshold_db > 0) & mask  # [B, H]
        steps = torch.arange(features.shape[1], device=features.device).expand_as(active)
        last = torch.where(active, steps, torch.full_like(steps, -1)).max(dim=1).values  # [B], -1: none heard
        at = last.clamp(min=0)
        rows = torch.arange(features.shape[0], device=features.device)
        heard_now = (last >= 0)[:, None]
        latched = self.step(state, features[rows, at], poses[rows, at])  # the state the last heard step leaves
        taken = mask.to(state.dtype).sum(1, keepdim=True)
        since = (mask & (steps > last[:, None])).to(state.dtype).sum(1, keepdim=True)
        kept = torch.cat([state[:, :AGE], state[:, AGE:] + taken], dim=1)
        latched = torch.cat([latched[:, :AGE], since], dim=1)
        return torch.where(heard_now, latched, kept)

    def _lateral_cosine(self, source_xy: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """[B, 1]: the cosine of the angle between the microphones' axis (+y, towards the left one) and the ray
        from their midpoint to the source: c * (time difference of arrival) / spacing in the far field."""
        p: OracleLatchParams = self.params  # type: ignore[assignment]
        center = pose[:, :3] + torch.tensor(p.mic_center, dtype=pose.dtype, device=pose.device)
        source = torch.cat([source_xy, torch.full_like(source_xy[:, :1], p.source_z)], dim=1)
        ray = source - center
        return ray[:, 1:2] / ray.norm(dim=1, keepdim=True).clamp(min=1e-6)

    def summary(self, state: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        p: OracleLatchParams = self.params  # type: ignore[assignment]
        heard = state[:, HEARD:HEARD + 1]
        age = (state[:, AGE:] / (p.horizon_s * self.control_rate)).clamp(max=1.0)
        here = pose[:, :2].to(state.dtype)
        if p.cue == "position":
            offset = (state[:, SOURCE] - here) * heard  # the source, seen from the arm
            return torch.cat([heard, offset * 5.0, age], dim=1)  # offsets in units of 20 cm
        heard_from = (state[:, ORIGIN] - here) * heard * 5.0  # where it was heard, seen from the arm
        if p.cue == "lateral":
            return torch.cat([heard, state[:, LATERAL:LATERAL + 1] * heard, heard_from, age], dim=1)
        # the bearing only: the unit direction from where it was heard, and that place seen from the arm
        ray = state[:, SOURCE] - state[:, ORIGIN]
        direction = ray / ray.norm(dim=1, keepdim=True).clamp(min=1e-6) * heard
        return torch.cat([heard, direction, heard_from, age], dim=1)
