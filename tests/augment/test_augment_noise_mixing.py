"""Properties of the noise augmentations (spatial and background), each stated exactly.

Notation: ``x`` the clean batch [B, C, S]; ``d = aug.augment(x, g)`` the draw, with ``d.noise`` the clip
*after* its level (zero for samples not picked), ``d.scales`` the per-channel factors and
``d.output == x + d.scales[..., None] * d.noise[:, None]``.
"""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from soundact.augment._mixing import MixDetails, mix
from soundact.augment.background_noise import BackgroundNoise
from soundact.augment.noise_sources import NoiseSource, SynthNoise
from soundact.augment.spatial_noise import SpatialNoise, spatial_scales

SR = 16000
MODES = ["complementary", "independent", "equal_power"]
PROPS = settings(max_examples=30, deadline=None)


class RandnNoise(NoiseSource):
    """Fast test clips: Gaussian noise with a random fraction of exact zeros (to test 'untouched where zero')."""

    def __init__(self, sample_rate: int = SR, zero_fraction: float = 0.3, zero_every: int = 0):
        self.sample_rate = sample_rate
        self.zero_fraction = zero_fraction
        self.zero_every = zero_every  # also zero every k-th sample, so even a 1-sample clip has a zero

    def sample(self, num_samples, generator=None):
        clip = torch.randn(num_samples, generator=generator)
        keep = torch.rand(num_samples, generator=generator) >= self.zero_fraction
        if self.zero_every:
            keep[:: self.zero_every] = False
        return clip * keep


def spatial(mode="complementary", source=None, **params) -> SpatialNoise:
    prm = SpatialNoise.Params.model_validate({"mode": mode, **params})
    return SpatialNoise(prm, sample_rate=SR, image_size=224, noise_source=source or RandnNoise())


def background(source=None, **params) -> BackgroundNoise:
    prm = BackgroundNoise.Params.model_validate(params)
    return BackgroundNoise(prm, sample_rate=SR, image_size=224, noise_source=source or RandnNoise())


@st.composite
def batches(draw, channels=2, max_len=300):
    """A float64 batch [B, C, S] of random amplitude; some samples entirely silent."""
    b = draw(st.integers(1, 4))
    s = draw(st.integers(1, max_len))
    seed = draw(st.integers(0, 2**31 - 1))
    amp = 10.0 ** draw(st.floats(-4, 1))
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(b, channels, s, generator=g, dtype=torch.float64) * amp
    silent = torch.tensor(draw(st.lists(st.booleans(), min_size=b, max_size=b)))
    x[silent] = 0.0
    return x


levels = st.sampled_from(
    [
        {"level": "snr_db", "level_range": (-10.0, 20.0)},
        {"level": "gain", "level_range": (0.0, 2.0)},
        {"level": "gain_db", "level_range": (-30.0, 6.0)},
    ]
)
seeds = st.integers(0, 2**31 - 1)


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# -- the modes ---------------------------------------------------------------------------------------
@PROPS
@given(x=batches(), level=levels, seed=seeds)
def test_complementary_keeps_the_channel_sum_plus_exactly_the_noise(x, level, seed):
    # L + R of the output == L + R of the clean input + n, n the exact (level-adjusted) clip used
    d = spatial("complementary", p=1.0, **level).augment(x, gen(seed))
    assert d.applied.all()
    torch.testing.assert_close(d.output.sum(dim=1), x.sum(dim=1) + d.noise, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(d.scales.sum(dim=1), torch.ones(x.shape[0], dtype=torch.float64), rtol=0, atol=1e-15)
    assert ((d.scales >= 0) & (d.scales <= 1)).all()


@PROPS
@given(x=batches(), level=levels, seed=seeds)
def test_equal_power_adds_exactly_the_noise_energy(x, level, seed):
    # sum over channels and time of (scale_c * n)^2 == sum over time of n^2, per sample
    d = spatial("equal_power", p=1.0, **level).augment(x, gen(seed))
    added = d.output - x
    energy = added.pow(2).sum(dim=(1, 2))
    torch.testing.assert_close(energy, d.noise.pow(2).sum(dim=1), rtol=1e-9, atol=1e-18)
    torch.testing.assert_close(d.scales.pow(2).sum(dim=1), torch.ones(x.shape[0], dtype=torch.float64))


def test_complementary_is_not_energy_preserving_but_equal_power_is():
    # the paper calls (s, 1-s) energy preserving; it keeps L+R, and its energy is (s^2 + (1-s)^2) of the clip's
    s = spatial_scales("complementary", 20000, gen(0))
    e = s.pow(2).sum(dim=1)
    assert e.min() >= 0.5 - 1e-12 and e.max() <= 1.0 + 1e-12
    assert abs(e.mean().item() - 2 / 3) < 0.01  # E[s^2 + (1-s)^2] = 2/3 for s ~ U(0, 1)
    torch.testing.assert_close(spatial_scales("equal_power", 1000, gen(0)).pow(2).sum(1), torch.ones(1000, dtype=torch.float64))


@PROPS
@given(x=batches(), seed=seeds)
def test_independent_scales_lie_in_the_unit_interval(x, seed):
    d = spatial("independent", p=1.0).augment(x, gen(seed))
    assert ((d.scales >= 0) & (d.scales <= 1)).all()
    torch.testing.assert_close(d.output, mix(x, d.noise, d.scales), rtol=0, atol=0)


def test_independent_scales_are_independent_uniforms():
    from scipy import stats

    s = spatial_scales("independent", 20000, gen(1))
    left, right = s[:, 0].numpy(), s[:, 1].numpy()
    # uncorrelated: a correlation this far from 0 has probability ~1e-6 at n = 20000
    assert abs(stats.pearsonr(left, right)[0]) < 0.035
    # each marginal U(0, 1); and the sum is not constant (it is in the complementary mode)
    assert stats.kstest(left, "uniform").pvalue > 1e-4 and stats.kstest(right, "uniform").pvalue > 1e-4
    assert (left + right).std() > 0.3
    # the joint is uniform on the square: each quadrant holds a quarter
    quad = ((left > 0.5) * 2 + (right > 0.5)).astype(int)
    counts = [(quad == q).mean() for q in range(4)]
    assert max(abs(c - 0.25) for c in counts) < 0.02


# -- p, eval, zeros, finiteness -----------------------------------------------------------------------
@PROPS
@given(x=batches(), mode=st.sampled_from(MODES), level=levels, seed=seeds)
def test_p_zero_is_the_identity(x, mode, level, seed):
    aug = spatial(mode, p=0.0, **level)
    out = aug(x, gen(seed))
    assert torch.equal(out, x)
    assert not aug.augment(x, gen(seed)).applied.any()
    assert torch.equal(background(p=0.0, **level)(x, gen(seed)), x)


@PROPS
@given(x=batches(), mode=st.sampled_from(MODES + ["background"]), seed=seeds)
def test_eval_mode_is_the_identity(x, mode, seed):
    src = RandnNoise(zero_fraction=0.0)
    aug = background(src, p=1.0) if mode == "background" else spatial(mode, src, p=1.0)
    aug.eval()
    assert torch.equal(aug(x, gen(seed)), x)
    aug.train()
    assert not torch.equal(aug(x, gen(seed)), x)  # the same module does change x in training


@PROPS
@given(x=batches(), mode=st.sampled_from(MODES + ["background"]), level=levels, seed=seeds)
def test_clean_signal_is_untouched_where_the_noise_is_zero(x, mode, level, seed):
    src = RandnNoise(zero_fraction=0.3, zero_every=3)
    aug = background(src, p=1.0, **level) if mode == "background" else spatial(mode, src, p=1.0, **level)
    d = aug.augment(x, gen(seed))
    zero = (d.noise == 0).unsqueeze(1).expand_as(x)
    assert zero.any() and (~zero).any() or x.shape[-1] < 3
    assert torch.equal(d.output[zero], x[zero])  # bit for bit


@PROPS
@given(
    x=batches(),
    mode=st.sampled_from(MODES + ["background"]),
    level=st.sampled_from(
        [
            {"level": "snr_db", "level_range": (-40.0, 60.0), "snr_floor_db": -120.0},
            {"level": "snr_db", "level_range": (-40.0, -40.0), "snr_floor_db": 0.0},
            {"level": "gain_db", "level_range": (-120.0, 40.0)},
            {"level": "gain", "level_range": (0.0, 100.0)},
        ]
    ),
    zero_fraction=st.sampled_from([0.0, 0.5, 1.0]),  # 1.0: every clip is silent
    seed=seeds,
)
def test_outputs_stay_finite(x, mode, level, zero_fraction, seed):
    src = RandnNoise(zero_fraction=zero_fraction)
    aug = background(src, p=1.0, **level) if mode == "background" else spatial(mode, src, p=1.0, **level)
    d = aug.augment(x, gen(seed))
    assert torch.isfinite(d.output).all() and torch.isfinite(d.noise).all() and torch.isfinite(d.gain).all()


def test_p_is_the_fraction_of_samples_that_get_noise():
    x = torch.randn(4000, 2, 8)
    for p in (0.1, 0.5, 0.9):
        d = spatial(p=p).augment(x, gen(3))
        assert abs(d.applied.double().mean().item() - p) < 0.03  # ~4 standard deviations at n = 4000
        rows = ~d.applied
        assert torch.equal(d.output[rows], x[rows]) and (d.scales[rows] == 0).all() and d.level[rows].isnan().all()
    assert spatial(p=1.0).augment(x, gen(3)).applied.all()


# -- background ----------------------------------------------------------------------------------------
@PROPS
@given(channels=st.integers(1, 4), seed=seeds, data=st.data())
def test_background_adds_the_identical_noise_to_every_channel(channels, seed, data):
    x = data.draw(batches(channels=channels))
    d = background(p=1.0).augment(x, gen(seed))
    assert torch.equal(d.scales, torch.ones_like(d.scales))
    added = d.output - x
    for c in range(channels):
        torch.testing.assert_close(added[:, c], d.noise, rtol=1e-12, atol=1e-12)
    # so every channel difference (the direction cue) is exactly as it was, up to rounding
    if channels > 1:
        torch.testing.assert_close(d.output[:, 1:] - d.output[:, :1], x[:, 1:] - x[:, :1], rtol=1e-12, atol=1e-12)


def test_spatial_modes_change_the_channel_difference():
    x = torch.zeros(64, 2, 100, dtype=torch.float64)
    for mode in MODES:
        d = spatial(mode, p=1.0, level="gain", level_range=(1.0, 1.0)).augment(x, gen(0))
        diff = d.output[:, 0] - d.output[:, 1]
        torch.testing.assert_close(diff, (d.scales[:, 0] - d.scales[:, 1])[:, None] * d.noise)
        assert d.scales[:, 0].std() > 0.1  # the balance varies from sample to sample


# -- level ----------------------------------------------------------------------------------------------
@PROPS
@given(x=batches(), mode=st.sampled_from(MODES + ["background"]), seed=seeds)
def test_snr_is_clean_power_per_channel_over_clip_power(x, mode, seed):
    # SNR_dB = 10 log10(mean_{c,t} x^2 / mean_t n^2), n the level-adjusted clip before channel scales;
    # a window quieter than snr_floor_db is measured against the floor
    floor_db = -50.0
    kw = dict(p=1.0, level="snr_db", level_range=(-10.0, 20.0), snr_floor_db=floor_db)
    src = RandnNoise(zero_fraction=0.0)
    aug = background(src, **kw) if mode == "background" else spatial(mode, src, **kw)
    d = aug.augment(x, gen(seed))
    p_clean = x.pow(2).mean(dim=(1, 2)).clamp(min=10 ** (floor_db / 10))
    p_noise = d.noise.pow(2).mean(dim=1)
    measured = 10 * torch.log10(p_clean / p_noise)
    torch.testing.assert_close(measured, d.level, rtol=0, atol=1e-6)
    assert ((d.level >= -10) & (d.level <= 20)).all()


def test_silent_clean_window_gets_noise_at_floor_minus_snr():
    x = torch.zeros(3, 2, 500, dtype=torch.float64)
    d = spatial(p=1.0, level="snr_db", level_range=(10.0, 10.0), snr_floor_db=-40.0, source=RandnNoise(zero_fraction=0)).augment(x, gen(0))
    power_db = 10 * torch.log10(d.noise.pow(2).mean(dim=1))
    torch.testing.assert_close(power_db, torch.full((3,), -50.0, dtype=torch.float64))


def test_a_silent_clip_adds_nothing_at_any_snr():
    x = torch.randn(4, 2, 50, dtype=torch.float64)
    d = spatial(p=1.0, level="snr_db", source=RandnNoise(zero_fraction=1.0)).augment(x, gen(0))
    assert (d.gain == 0).all() and torch.equal(d.output, x)


@pytest.mark.parametrize("level,rng,to_gain", [("gain", (0.2, 0.7), lambda v: v), ("gain_db", (-20.0, 3.0), lambda v: 10 ** (v / 20))])
def test_gain_levels_scale_the_raw_clip(level, rng, to_gain):
    src = RandnNoise(zero_fraction=0.0)
    aug = spatial(p=1.0, level=level, level_range=rng, source=src)
    x = torch.randn(256, 2, 64, dtype=torch.float64)
    d = aug.augment(x, gen(5))
    assert ((d.level >= rng[0]) & (d.level <= rng[1])).all()
    torch.testing.assert_close(d.gain, to_gain(d.level))
    # the same generator state reproduces the raw clips: n == gain * clip
    g = gen(5)
    torch.rand(256, generator=g, dtype=torch.float64)  # the p draw comes first
    clips = src.sample_batch(256, 64, g).double()
    torch.testing.assert_close(d.noise, d.gain[:, None] * clips)


# -- determinism, real sources, errors --------------------------------------------------------------------
def test_draws_are_reproducible_under_a_generator():
    aug = spatial("independent", source=SynthNoise(SR), p=0.5)
    x = torch.randn(8, 2, 3200)
    a, b = aug(x, gen(7)), aug(x, gen(7))
    assert torch.equal(a, b)
    assert not torch.equal(a, aug(x, gen(8)))


def test_default_params_work_end_to_end_with_synthesised_noise():
    aug = SpatialNoise(SpatialNoise.Params(), sample_rate=SR, image_size=224)
    x = 0.05 * torch.randn(16, 2, 2 * SR)
    d = aug.augment(x, gen(0))
    assert isinstance(d, MixDetails) and d.output.shape == x.shape and d.output.dtype == x.dtype
    assert 0 < d.applied.sum() < 16  # p = 0.5
    assert torch.isfinite(d.output).all()


@pytest.mark.parametrize("channels", [1, 3])
def test_spatial_refuses_non_stereo_input(channels):
    with pytest.raises(ValueError, match=rf"stereo waveforms \[B, 2, S\].*got {channels} channel"):
        spatial()(torch.zeros(2, channels, 10))


@pytest.mark.parametrize(
    "x,match",
    [
        (torch.zeros(2, 10), r"expects waveforms \[B, C, S\], got \(2, 10\)"),
        (torch.zeros(2, 2, 10, dtype=torch.int16), "floating-point"),
        (torch.tensor([[[0.0, math.nan]] * 2]), "NaN or infinite"),
        (torch.tensor([[[0.0, math.inf]] * 2]), "NaN or infinite"),
    ],
)
def test_bad_input_is_refused_clearly(x, match):
    with pytest.raises(ValueError, match=match):
        spatial()(x)
    with pytest.raises(ValueError, match=match.replace("Spatial", "Background")):
        background()(x)


def test_noise_source_at_the_wrong_rate_is_refused():
    with pytest.raises(ValueError, match="48000 Hz clips but the audio is 16000 Hz"):
        spatial(source=RandnNoise(sample_rate=48000))


def test_mix_checks_shapes():
    with pytest.raises(ValueError, match=r"noise \[B, S\].*\(2, 9\)"):
        mix(torch.zeros(2, 2, 10), torch.zeros(2, 9), torch.zeros(2, 2))


def test_a_gpu_generator_is_refused_with_a_reason():
    class FakeGen:
        device = torch.device("meta")

    with pytest.raises(ValueError, match="CPU torch.Generator"):
        spatial().augment(torch.zeros(1, 2, 4), FakeGen())  # type: ignore[arg-type]
