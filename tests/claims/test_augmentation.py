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
import torch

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


# -- what the encoder is given in training: the spec's augmentations as the policy applies them ---------------------
# Rows (c) compare what each spec's *training* adds to the audio, so the draws above (the augmentation called by
# hand, forced to p = 1) are not enough: the policy must apply it, at the spec's p, in training only. Measured on
# the held-out probe windows (claims/probes.py), 4 training-mode passes: the share of windows changed, and the
# spread of the added power's left share over the changed ones (the distractor's balance). Measured over seeds 0-2
# (AMD EPYC): the spatial specs change 0.45-0.50 of the windows (p = 0.5) with a balance spread of 0.32-0.38;
# background_aug 0.48-0.52 with a spread of 0.000; no_audio_aug none; none of them in eval mode.
SPATIAL_SPECS = ("ours", "spatial_aug", "ours_flow")
DRAWS = 4


def heard_in_training(name: str, obs: dict, seed: int = 0) -> dict[str, float]:
    """What spec ``name``'s audio encoder is given by the policy in training mode, against the clean windows."""
    from helpers import tiny_spec

    torch.manual_seed(seed)
    policy = SoundActPolicy(tiny_spec(name))
    policy.normalizer.fit({"state": obs["state"].flatten(0, 1), "action": torch.zeros(2, policy.spec.action.dim)})
    heard: list[torch.Tensor] = []
    policy.audio.register_forward_pre_hook(lambda module, args: heard.append(args[0].detach().double()))
    clean = obs["audio"].double()
    changed, balance = [], []
    with torch.no_grad():
        for mode in [True] * DRAWS + [False]:
            policy.train(mode)
            policy.encode(obs)
            added = heard.pop() - clean
            power = added.pow(2).mean(-1)  # [B, 2]
            hit = power.sum(1) > 1e-12
            if mode:
                changed.append(hit.double())
                balance.append(power[hit, 0] / power[hit].sum(1))
            else:
                eval_changed = float(hit.double().mean())
    share = torch.cat(balance)
    return {"changed": float(torch.cat(changed).mean()), "balance_std": float(share.std()) if len(share) > 1 else 0.0,
            "eval_changed": eval_changed}


@pytest.fixture(scope="module")
def probe_obs(demos):
    from claims.probes import still_windows
    from helpers import tiny_spec

    return still_windows(demos[1], tiny_spec("ours"))[0]


@pytest.mark.parametrize("name", SPATIAL_SPECS)
def test_the_policy_trains_on_the_spatial_mix_at_the_specs_rate(probe_obs, name):
    got = heard_in_training(name, probe_obs)
    p = SoundActPolicy(load_spec(SPECS / f"{name}.yaml")).audio_augment[0].params.p
    n = DRAWS * len(probe_obs["audio"])
    assert abs(got["changed"] - p) <= 4 * (p * (1 - p) / n) ** 0.5, f"{name}: {got} (p = {p})"
    assert got["balance_std"] >= BALANCE_STD_MIN, f"{name}: the distractor's balance does not move: {got}"
    assert got["eval_changed"] == 0.0, f"{name}: augmented in eval mode: {got}"


def test_background_augmentation_is_centred_and_no_augmentation_adds_nothing(probe_obs):
    background = heard_in_training("background_aug", probe_obs)
    assert background["changed"] > 0.3 and background["balance_std"] < 0.05, background
    assert heard_in_training("no_audio_aug", probe_obs)["changed"] == 0.0
