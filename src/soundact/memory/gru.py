"""``gru``: a learned recurrent memory over the per-step spatial features and the arm's position.

A GRU cell takes, at every control step, the step's features (:mod:`.features`) and the arm's position; its hidden
state is the memory. Trained through the policy's loss over each window's ``history_steps`` steps (back-propagation
through time), it can learn what to keep of a sound that stopped and how the arm's motion since changes it.
"""

from __future__ import annotations

import torch
from torch import nn

from .base import POSE_DIMS, AudioMemory
from .features import N_FEATURES
from .params import GruMemoryParams


class GruMemory(AudioMemory):
    """A GRU over each step's spatial features and the arm's position: learned, carried across chunks."""

    Params = GruMemoryParams

    def __init__(self, params: GruMemoryParams, **context):
        self.state_dim = params.hidden
        self.summary_dim = params.hidden + POSE_DIMS
        super().__init__(params, **context)
        self.cell = nn.GRUCell(N_FEATURES + POSE_DIMS, params.hidden)

    def step(self, state: torch.Tensor, features: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        x = torch.cat([features, pose[:, :POSE_DIMS]], dim=1).to(state.dtype)
        return self.cell(x, state)

    def summary(self, state: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        return torch.cat([state, pose[:, :POSE_DIMS].to(state.dtype)], dim=1)
