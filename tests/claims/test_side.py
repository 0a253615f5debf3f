"""Claim: a stereo magnitude encoder tells left from right; one microphone, or the camera before the clock is in
view, cannot (Table I (a): ours > mono, ours > vision-only).

The side probe (claims/probes.py): each spec's own perception (tiny profile: encoders + fusion, its augmentations
on while training) plus a linear readout, trained 100 Adam steps (lr 1e-3, batch 32) on the 131 windows of 40
simulated demonstrations between the clock's first beep and the expert's first move, scored (balanced accuracy
over the two sides) on the 60 such windows of 20 held-out episodes. The arm has not moved and the clock is out of
view in every window, and the state is not given to the readout, so only the sound can tell the side.

Measured over probe seeds 0-4 on an Intel Xeon (2 cores, shared), torch 2.14, the same demonstrations:
- ours (2-channel STFT magnitude): held-out 0.76-0.85 (train 0.84-0.94);
- av_mono (ours with the left microphone only): held-out 0.50-0.60; the left microphone alone keeps a weak
  level cue (a clock on the left is louder in it), hence above 0.5 on some seeds;
- vision_only: held-out 0.50 on every seed (the readout settles on one side).
STEREO_MIN = 0.70 sits between ours' lowest and the others' highest. With the held-out microphones swapped, ours'
trained readout answers the wrong side: 0.10-0.20 over the same seeds (threshold 1 - STEREO_MIN = 0.30).
"""

from __future__ import annotations

import pytest

from claims.probes import side_probe
from helpers import tiny_spec

pytestmark = pytest.mark.claims

STEREO_MIN = 0.70
SEED = 0


def swap_microphones(obs):
    return {**obs, "audio": obs["audio"].flip(1)}


@pytest.fixture(scope="module")
def ours_probe(demos):
    return side_probe(tiny_spec("ours"), *demos, seed=SEED, variants={"swapped": swap_microphones})


def test_the_probe_windows_are_before_the_move_and_cover_both_sides(demos):
    from claims.probes import still_windows

    obs, left = still_windows(demos[1], tiny_spec("ours"))
    assert len(left) >= 40 and 0.3 <= float(left.mean()) <= 0.7
    # the arm has not moved across in any probe window (the start pose is at y = 0; the hand settling on the
    # controls while the expert reacts moves it ~1 cm at most; the clock is 30-50 cm to the side)
    assert float(obs["state"][:, :, 1].abs().max()) < 0.02


def test_stereo_magnitude_tells_left_from_right(ours_probe):
    assert ours_probe["heldout"] >= STEREO_MIN, ours_probe


def test_swapping_the_microphones_flips_the_answer(ours_probe):
    # the readout learned "which channel is louder", not something else about the episodes
    assert ours_probe["swapped"] <= 1.0 - STEREO_MIN, ours_probe


@pytest.mark.parametrize("name", ["av_mono", "vision_only"])
def test_one_microphone_or_the_camera_alone_cannot(demos, name):
    # av_mono is ours with its 2-channel encoder swapped for one microphone: the stereo check must fail on it
    result = side_probe(tiny_spec(name), *demos, seed=SEED)
    assert result["heldout"] < STEREO_MIN, result
