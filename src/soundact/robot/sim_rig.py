"""The simulator as a rig: ``RingOffEnv`` behind the arm protocol, its wrist camera and microphones as fakes.

Each observation the environment returns is published with the loop's clock: the frame stamped at the time it
shows, the audio block stamped with its first sample's time (a block covers the control period before it).
With no latencies the live streams then give the policy exactly what ``evaluate`` gives it, so
``soundact run --rig sim.yaml`` scores like ``soundact eval`` on the same scenarios.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from .arm import ArmState
from .audio import FedAudio
from .camera import FakeCamera

log = logging.getLogger(__name__)


class SimArm:
    """``RingOffEnv`` as an :class:`~.arm.Arm`; ``done`` and ``info`` tell the loop when the episode has ended."""

    def __init__(self, env, camera: FakeCamera, audio: FedAudio, clock, control_rate: float):
        from ..sim.env import BLOCK
        from ..sim.sounds import FS

        self.env, self.camera, self.audio, self.clock = env, camera, audio, clock
        self.period = 1.0 / float(control_rate)
        self.block_s = BLOCK / FS
        self.done = True
        self.info: dict = {}
        self.steps = 0
        self.stops = 0
        self.watch: Any = None  # the episode's EpisodeWatch (the evaluation's own notes), from begin()

    def begin(self, scenario) -> None:
        obs, self.info = self.env.reset(seed=scenario.seed, options={"scenario": scenario})
        self.done, self.steps = False, 0
        from ..experiments.evaluate import EpisodeWatch  # (here: the evaluation imports the simulator)

        self.watch = EpisodeWatch(self.env, self.info)
        self._t = self.clock.now()
        self._publish(obs)

    def _publish(self, obs: dict) -> None:
        self.camera.push(self._t, obs["image"])
        self.audio.push(self._t - self.block_s, obs["audio"])
        self._state = obs["state"]

    def read_state(self) -> ArmState:
        s = self._state
        return ArmState(np.asarray(s[:3]), None, float(s[3]))

    def move_relative(self, translation, rotation=None) -> None:
        if self.done:
            return  # the episode is over; the loop notices at its next check
        obs, _, terminated, truncated, self.info = self.env.step(np.asarray(translation, np.float32))
        self.steps += 1
        self.watch.step(self.env, self.info, self.steps)
        self.done = bool(terminated or truncated)
        self._t += self.period  # this observation is what the next control step sees
        self._publish(obs)

    def stop(self) -> None:
        self.stops += 1  # the simulated tip stops by itself

    def close(self) -> None:
        self.env.close()


class SimEpisodes:
    """Which scenario each episode plays: ``evaluate``'s fixed list for ``run``, ``collect``'s seeds for ``record``."""

    def __init__(self, setting: str, scenarios: list | None = None, seed: int = 0):
        self.setting, self.seed = setting, int(seed)
        self._scenarios = scenarios

    def scenario(self, i: int):
        if self._scenarios is not None:
            return self._scenarios[i]
        from ..sim.scenarios import sample_scenario

        return sample_scenario(self.setting, self.seed + i)

    def __len__(self) -> int:
        return len(self._scenarios) if self._scenarios is not None else 1 << 30


def build_sim(rig, *, image_size: int, clock, control_rate: float):
    """The env, the fakes fed from it, and the :class:`SimArm`."""
    from ..sim import RingOffEnv
    from ..sim.sounds import FS

    kwargs = {"max_episode_steps": rig.sim.max_steps} if rig.sim.max_steps else {}
    env = RingOffEnv(setting=rig.sim.setting, image_size=rig.sim.image_size or image_size, **kwargs)
    camera = FakeCamera("sim wrist camera", timeout_s=0.5)
    audio = FedAudio(FS, name="sim microphones")
    return SimArm(env, camera, audio, clock, control_rate), camera, audio
