"""The one sound library: both families by qualified name, one signature, either side drawing from either family."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from soundact.audio import aug_synths, library, sim_synths
from soundact.augment.noise_sources import SYNTH_KINDS, TARGET_RMS, SynthNoise
from soundact.sim import sounds


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.asarray(x, np.float64) ** 2)))


def test_both_families_are_in_the_one_library():
    assert library.names("sim") == tuple(f"sim.{k}" for k in sounds.DISTRACTOR_KINDS)
    assert library.names("aug") == tuple(f"aug.{k}" for k in SYNTH_KINDS)
    assert set(library.names()) == set(library.names("sim")) | set(library.names("aug"))
    for s in library.SOUNDS.values():
        assert s.description and s.name == f"{s.family}.{s.kind}"


def test_short_names_resolve_in_the_callers_family():
    assert library.lookup("beep", "sim").generate is sim_synths.beep
    assert library.lookup("beep", "aug").generate is aug_synths.GENERATORS["beep"]
    assert library.lookup("aug.chords", "sim").family == "aug"  # qualified names work from either side
    with pytest.raises(library.UnknownSoundError, match=r"unknown distractor kind 'beep'; expected one of sim\.music"):
        library.lookup("beep")  # ambiguous without a family
    with pytest.raises(library.UnknownSoundError, match=r"'sim\.chords'"):
        library.lookup("sim.chords", "sim")


def test_own_family_output_is_exactly_the_familys_generator():
    a = library.synthesise("music", 9000, 48000, np.random.default_rng(4), family="sim")
    np.testing.assert_array_equal(a, sim_synths.music(9000, 48000, np.random.default_rng(4)))
    b = library.synthesise("aug.clicks", 9000, 16000, torch.Generator().manual_seed(4))
    want = aug_synths._scale_to_rms(aug_synths.GENERATORS["clicks"](9000, 16000, torch.Generator().manual_seed(4)))
    np.testing.assert_array_equal(b, want.float().numpy())


@pytest.mark.parametrize("name", ["aug.chords", "aug.babble"])
def test_the_simulator_can_draw_an_augmentation_kind(name):
    a = sounds.synthesise(name, 24000, 48000, np.random.default_rng(0))
    b = sounds.synthesise(name, 24000, 48000, np.random.default_rng(0))
    c = sounds.synthesise(name, 24000, 48000, np.random.default_rng(1))
    assert a.dtype == np.float32 and a.shape == (24000,) and np.isfinite(a).all()
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert rms(a) == pytest.approx(sounds.REFERENCE_RMS, rel=1e-4)  # the simulator's level, not the bank's


def test_the_augmentations_can_draw_a_simulator_kind():
    src = SynthNoise(16000, ["sim.music", "babble"])
    g = lambda s: torch.Generator().manual_seed(s)  # noqa: E731
    a = src.synthesise("sim.music", 8000, g(0))
    assert a.dtype == torch.float32 and a.shape == (8000,)
    assert torch.equal(a, src.synthesise("sim.music", 8000, g(0)))
    assert not torch.equal(a, src.synthesise("sim.music", 8000, g(1)))
    assert rms(a) == pytest.approx(TARGET_RMS, rel=1e-4)  # the bank's level
    assert src.sample_batch(4, 1000, g(2)).shape == (4, 1000)


def test_bad_arguments_name_what_was_wrong():
    with pytest.raises(ValueError, match="n must be a whole number of samples >= 0, got -1"):
        library.synthesise("sim.beep", -1, 48000, np.random.default_rng(0))
    with pytest.raises(ValueError, match="rate must be a positive whole number of Hz, got 0"):
        library.synthesise("sim.beep", 10, 0, np.random.default_rng(0))
    with pytest.raises(TypeError, match="rng must be a numpy.random.Generator or a torch.Generator, got int"):
        library.synthesise("sim.beep", 10, 48000, 3)  # type: ignore[arg-type]
    assert library.synthesise("aug.tone", 0, 16000, None).shape == (0,)
