"""Claim: the spatial audio augmentation (Eq. 1) keeps the target's side recoverable while it moves the
distractor's balance, so a policy trained with it cannot lean on "the louder side" of whatever else it hears.

Measured on the simulated clock itself: one second of each held-out episode's stereo audio after the clock's first
beep; the side is the sign of the inter-channel level difference (ILD). The augmentation is the spec's own,
forced to p = 1, 10 draws over the 20 windows.

Measured over draw seeds 0-4 (Intel Xeon, 2 cores, torch 2.14):
- side kept (augmented ILD sign == clean ILD sign): ours + CPU profile (SNR 5..20 dB) 1.000 on every seed;
  ours at the paper's level (SNR -5..15 dB) 0.935-0.970; a broken level, the distractor 10-20 dB above the clock,
  0.455-0.540. Threshold 0.90.
- the distractor's balance (share of the added power in the left channel; std over draws): spatial 0.362-0.393;
  background_aug (identical noise on both channels) 0.000-0.035. Threshold 0.25.
- the distractor's side agrees with the target's in 0.43-0.52 of the draws (independent of it); bounds 0.3-0.7.
"""

from __future__ import annotations

import pytest

from claims.signals import augmentation_draws, clock_windows
from helpers import SPECS
from soundact.policy import SoundActPolicy
from soundact.specs import load_spec

pytestmark = pytest.mark.claims

KEPT_MIN = 0.90
BALANCE_STD_MIN = 0.25
SEEDS = range(2)  # the measurement above used 0-4; two are enough to catch a regression


def audio_augmentation(name: str, *profiles):
    (aug,) = SoundActPolicy(load_spec(SPECS / f"{name}.yaml", *profiles)).audio_augment
    return aug


@pytest.fixture(scope="module")
def clock(demos):
    x = clock_windows(demos[1])
    assert x.abs().amax(-1).min() > 0, "a held-out window without the clock"
    return x


def keeps_side(aug, clock, seed) -> float:
    return float(augmentation_draws(aug, clock, 10, seed)["kept"].mean())


def moves_balance(aug, clock, seed) -> tuple[float, float]:
    d = augmentation_draws(aug, clock, 10, seed)
    left = d["balance"] > 0.5
    return float(d["balance"].std()), float((left == d["target_left"]).double().mean())


@pytest.mark.parametrize("profiles", [("cpu",), ()], ids=["cpu-profile", "paper-level"])
@pytest.mark.parametrize("seed", SEEDS)
def test_spatial_augmentation_keeps_the_targets_side(clock, profiles, seed):
    aug = audio_augmentation("ours", *profiles)
    assert aug.params.mode == "complementary"
    assert keeps_side(aug, clock, seed) >= KEPT_MIN


@pytest.mark.parametrize("seed", SEEDS)
def test_spatial_augmentation_moves_the_distractors_balance(clock, seed):
    spread, agree = moves_balance(audio_augmentation("ours", "cpu"), clock, seed)
    assert spread >= BALANCE_STD_MIN
    assert 0.3 <= agree <= 0.7, "the distractor's side follows the target's"


def test_the_balance_check_rejects_background_noise(clock):
    # the spatial part switched off: the same clip on both channels never moves
    spread, _ = moves_balance(audio_augmentation("background_aug", "cpu"), clock, 0)
    assert spread < BALANCE_STD_MIN


def test_the_side_check_rejects_a_distractor_louder_than_the_clock(clock):
    loud = {"components": {"spatial_noise": {"level_range": [-20.0, -10.0]}}}
    assert keeps_side(audio_augmentation("ours", loud), clock, 0) < KEPT_MIN
