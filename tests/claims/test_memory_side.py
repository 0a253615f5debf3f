"""Claim (beyond the paper): after the sound has stopped, the `bearing_latch` memory still tells left from right;
the policy's own window, silent by then, cannot.

On the simulator's own audio: the ten fixed episodes of `sound_stops_1s` and of `single_beep`, played with the arm
held (no images rendered) until the env releases it, i.e. until the clock has been silent for 2.5 s. At the
release, the memory's latched level difference (and GCC-PHAT delay) is read off its state; the last 2 s window is
checked to hold no alarm. The features come from the same function training uses, on the episode's audio at the
policy's 16 kHz.

Measured on a 2-core AMD EPYC (AVX-512), torch 2.14: the power-weighted latch gets the side from the ILD in 10/10
of each setting, and from the delay in 10/10 and 9/10. The latch it replaced (smoothing towards the newest heard
steps: the reverberant tail) got it from the ILD in about half of the held episodes of the memory-mix demonstrations.
Threshold: 9 of 10, one miss allowed per setting for a draw of the room's tail.
"""

from __future__ import annotations

import pytest
import torch
import torchaudio

from soundact.memory.bearing_latch import BearingLatchMemory
from soundact.memory.features import LEVEL
from soundact.memory.params import BearingLatchParams
from soundact.sim.env import record_held_start
from soundact.sim.scenarios import scenario_set

pytestmark = pytest.mark.claims

RATE = 16_000
MIN_CORRECT = 9


@pytest.fixture(scope="module")
def latch():
    return BearingLatchMemory(BearingLatchParams(), width=16, sample_rate=RATE, state_dim=4, audio_channels=2,
                              control_rate=20.0)


@pytest.mark.parametrize("setting", ["sound_stops_1s", "single_beep"])
def test_the_latch_tells_the_side_at_release_and_the_window_is_silent(latch, setting):
    correct_ild = correct_lag = 0
    for scenario in scenario_set(setting):
        audio48, ends48, tip = record_held_start(setting, scenario)
        audio = torchaudio.functional.resample(torch.from_numpy(audio48).float(), 48_000, RATE)
        ends = torch.from_numpy(ends48 // 3)
        features = latch.episode_features(audio, ends)
        steps = features.shape[0]
        poses = torch.tensor(tip, dtype=torch.float32).expand(steps, 3)[None]
        state = latch.scan(features[None], poses, torch.ones(1, steps, dtype=torch.bool))
        heard, cues, _ = latch.estimate(state)
        assert heard.item() == 1.0, f"{setting} seed {scenario.seed}: the alarm was never heard"
        window = features[-40:]  # the policy's 2 s window at the release: the alarm is gone from it
        assert float(window[:, LEVEL].max()) * 60 < -55, f"{setting} seed {scenario.seed}: the window still hears it"
        left = scenario.clock_side == "left"
        correct_ild += (float(cues[0, 0]) > 0) == left  # louder on the left
        correct_lag += (float(cues[0, 1]) < 0) == left  # the right channel lags
    assert correct_ild >= MIN_CORRECT and correct_lag >= MIN_CORRECT, (setting, correct_ild, correct_lag)
