"""The simulated beyond-sight ring-off task: a MuJoCo scene, stereo room acoustics, a scripted expert, and the
paper's four evaluation settings. Importing this package registers the gymnasium id ``soundact/RingOff-v0``.
"""

from __future__ import annotations

import os
import sys

# MuJoCo picks its OpenGL backend when first imported; headless Linux needs EGL (a user's own choice wins)
if sys.platform.startswith("linux"):
    os.environ.setdefault("MUJOCO_GL", "egl")

# torchvision's native libraries crash the process (segfault) when first loaded after MuJoCo has made an EGL
# context (seen with Mesa's EGL on a CPU); timm and diffusers load them, so load them before any rendering.
try:  # noqa: SIM105
    import torchvision  # noqa: E402, F401
except ImportError:
    pass

import gymnasium as _gym  # noqa: E402

from ..settings import ALL_SETTINGS, MEMORY_SETTINGS, SETTINGS  # noqa: E402
from .env import ACTION_NAMES, CONTROL_RATE, MAX_EPISODE_STEPS, STATE_NAMES, RingOffEnv  # noqa: E402
from .scenarios import Scenario, sample_scenario, sample_training_scenario, scenario_set  # noqa: E402

ENV_ID = "soundact/RingOff-v0"

if ENV_ID not in _gym.registry:
    # the env truncates at 280 steps itself, so no TimeLimit wrapper on top
    _gym.register(id=ENV_ID, entry_point="soundact.sim.env:RingOffEnv", disable_env_checker=False)

__all__ = [
    "ACTION_NAMES",
    "ALL_SETTINGS",
    "CONTROL_RATE",
    "ENV_ID",
    "MAX_EPISODE_STEPS",
    "MEMORY_SETTINGS",
    "SETTINGS",
    "STATE_NAMES",
    "RingOffEnv",
    "Scenario",
    "sample_scenario",
    "sample_training_scenario",
    "scenario_set",
]
