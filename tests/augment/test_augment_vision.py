"""Random crop and colour jitter on frames [B, T, 3, H, W] in [0, 1]."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st

from soundact.augment.color_jitter import ColorJitter, hsv_to_rgb, rgb_to_hsv
from soundact.augment.random_crop import RandomCrop

PROPS = settings(max_examples=25, deadline=None)
seeds = st.integers(0, 2**31 - 1)


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def crop(**params) -> RandomCrop:
    return RandomCrop(RandomCrop.Params(**params), sample_rate=16000, image_size=32)


def jitter(**params) -> ColorJitter:
    return ColorJitter(ColorJitter.Params(**params), sample_rate=16000, image_size=32)


@st.composite
def frames(draw, min_side=4, max_side=24):
    b, t = draw(st.integers(1, 3)), draw(st.integers(1, 3))
    h, w = draw(st.integers(min_side, max_side)), draw(st.integers(min_side, max_side))
    return torch.rand(b, t, 3, h, w, generator=gen(draw(seeds)))


def reference_crop(x: torch.Tensor, top: int, left: int, ch: int, cw: int) -> torch.Tensor:
    """Crop then resize, the plain way."""
    b, t, c, h, w = x.shape
    part = x.reshape(b * t, c, h, w)[:, :, top : top + ch, left : left + cw]
    return F.interpolate(part, size=(h, w), mode="bilinear", align_corners=False).view_as(x)


# -- random crop ---------------------------------------------------------------------------------------
@PROPS
@given(x=frames(), scale=st.floats(0.3, 1.0), seed=seeds, training=st.booleans())
def test_crop_keeps_shape_and_value_range(x, scale, seed, training):
    aug = crop(scale=scale).train(training)
    out = aug(x, gen(seed))
    assert out.shape == x.shape and out.dtype == x.dtype
    # bilinear weights are convex: every output pixel lies within the input's range
    assert out.min() >= x.min() - 1e-6 and out.max() <= x.max() + 1e-6


@PROPS
@given(x=frames(), scale=st.floats(0.3, 0.99), seed=seeds)
def test_eval_is_the_centre_crop_resized_not_the_identity(x, scale, seed):
    aug = crop(scale=scale).eval()
    h, w = x.shape[-2:]
    ch, cw = aug.crop_size(h, w)
    out = aug(x, gen(seed))
    torch.testing.assert_close(out, reference_crop(x, (h - ch) // 2, (w - cw) // 2, ch, cw), rtol=0, atol=1e-5)
    assert torch.equal(out, aug(x, gen(seed + 1)))  # deterministic in eval


def test_paper_scale_on_224_frames():
    aug = crop()
    assert aug.params.scale == 0.95 and aug.crop_size(224, 224) == (213, 213)
    x = torch.rand(2, 2, 3, 224, 224)
    assert not torch.allclose(aug.eval()(x), x)  # eval crops too (train/eval consistency)


@PROPS
@given(x=frames(max_side=12), seed=seeds)
def test_a_training_crop_is_one_of_the_valid_crops(x, seed):
    aug = crop(scale=0.75)
    b, t, c, h, w = x.shape
    ch, cw = aug.crop_size(h, w)
    out = aug(x, gen(seed))
    for i in range(b):
        candidates = [reference_crop(x[i : i + 1], y0, x0, ch, cw) for y0 in range(h - ch + 1) for x0 in range(w - cw + 1)]
        assert any(torch.allclose(out[i : i + 1], cand, atol=1e-5) for cand in candidates)


def test_crop_same_for_all_frames_unless_asked_otherwise():
    one = torch.rand(8, 1, 3, 20, 20, generator=gen(0))
    x = one.expand(8, 3, 3, 20, 20).contiguous()
    out = crop(scale=0.6)(x, gen(1))
    assert torch.equal(out[:, 0], out[:, 1]) and torch.equal(out[:, 0], out[:, 2])
    out = crop(scale=0.6, same_for_frames=False)(x, gen(1))
    assert not torch.equal(out[:, 0], out[:, 1])


def test_crop_differs_between_samples_and_is_reproducible():
    x = torch.rand(1, 1, 3, 20, 20, generator=gen(0)).expand(16, 1, 3, 20, 20).contiguous()
    aug = crop(scale=0.6)
    out = aug(x, gen(2))
    assert len({tuple(o.flatten()[:5].tolist()) for o in out}) > 1
    assert torch.equal(out, aug(x, gen(2)))


def test_crop_scale_one_is_the_identity():
    x = torch.rand(2, 2, 3, 10, 10)
    assert torch.equal(crop(scale=1.0)(x), x)


@pytest.mark.parametrize("aug", [crop, jitter])
def test_vision_input_checks(aug):
    with pytest.raises(ValueError, match=r"\[B, T, 3, H, W\], got \(2, 3, 8, 8\)"):
        aug()(torch.zeros(2, 3, 8, 8))
    with pytest.raises(ValueError, match=r"\[B, T, 3, H, W\], got \(1, 1, 4, 8, 8\)"):
        aug()(torch.zeros(1, 1, 4, 8, 8))
    with pytest.raises(ValueError, match="floating-point"):
        aug()(torch.zeros(1, 1, 3, 8, 8, dtype=torch.uint8))


# -- colour jitter ------------------------------------------------------------------------------------
def test_jitter_eval_and_zero_ranges_are_the_identity():
    x = torch.rand(3, 2, 3, 8, 8)
    assert torch.equal(jitter().eval()(x, gen(0)), x)
    assert torch.equal(jitter(brightness=0, contrast=0, saturation=0, hue=0)(x, gen(0)), x)


@PROPS
@given(x=frames(), seed=seeds, b=st.floats(0, 1), c=st.floats(0, 1), s=st.floats(0, 1), h=st.floats(0, 0.5))
def test_jitter_stays_in_unit_range(x, seed, b, c, s, h):
    out = jitter(brightness=b, contrast=c, saturation=s, hue=h)(x, gen(seed))
    assert out.shape == x.shape and torch.isfinite(out).all()
    assert out.min() >= 0.0 and out.max() <= 1.0


@PROPS
@given(seed=seeds)
def test_jitter_is_the_same_for_every_frame_of_a_sample_and_differs_between_samples(seed):
    one = torch.rand(1, 1, 3, 6, 6, generator=gen(seed))
    x = one.expand(4, 2, 3, 6, 6).contiguous()
    out = jitter()(x, gen(seed))
    assert torch.equal(out[:, 0], out[:, 1])
    assert not torch.allclose(out[0], out[1])


def test_brightness_only_multiplies_by_the_drawn_factor():
    x = torch.rand(5, 2, 3, 4, 4) * 0.5  # factors up to 1.3 never clip these
    aug = jitter(brightness=0.3, contrast=0, saturation=0, hue=0)
    f = aug.factors(5, gen(4))["brightness"]
    assert ((f >= 0.7) & (f <= 1.3)).all()
    torch.testing.assert_close(aug(x, gen(4)), x * f.float().view(5, 1, 1, 1, 1))


def test_saturation_zero_factor_gives_gray_and_gray_is_hue_invariant():
    x = torch.rand(2, 1, 3, 5, 5)
    g = jitter(brightness=0, contrast=0, saturation=0, hue=0.5)
    grey = x.mean(dim=2, keepdim=True).expand_as(x).contiguous()
    torch.testing.assert_close(g(grey, gen(0)), grey, rtol=0, atol=1e-6)  # a hue turn leaves greys alone
    sat = jitter(brightness=0, contrast=0, saturation=1.0, hue=0)
    factors = {"brightness": torch.ones(2), "contrast": torch.ones(2), "saturation": torch.zeros(2), "hue": torch.zeros(2)}
    out = sat.apply(x, factors)
    assert torch.allclose(out[:, :, 0], out[:, :, 1], atol=1e-6) and torch.allclose(out[:, :, 1], out[:, :, 2], atol=1e-6)


def test_hue_rotation_of_primaries():
    red = torch.tensor([1.0, 0.0, 0.0]).view(1, 1, 3, 1, 1)
    aug = jitter(brightness=0, contrast=0, saturation=0, hue=0.5)
    out = aug.apply(red, {"hue": torch.tensor([1 / 3])})
    torch.testing.assert_close(out.flatten(), torch.tensor([0.0, 1.0, 0.0]), rtol=0, atol=1e-6)  # red -> green


@PROPS
@given(x=frames(max_side=8))
def test_hsv_round_trip(x):
    hsv = rgb_to_hsv(x)
    assert hsv.min() >= 0 and hsv.max() <= 1
    torch.testing.assert_close(hsv_to_rgb(hsv), x, rtol=0, atol=1e-5)


def test_hue_matches_torchvision_when_available():
    tvf = pytest.importorskip("torchvision.transforms.v2.functional")
    x = torch.rand(1, 1, 3, 16, 16, generator=gen(3))
    aug = jitter(brightness=0, contrast=0, saturation=0, hue=0.5)
    for h in (-0.4, -0.1, 0.05, 0.3):
        ours = aug.apply(x, {"hue": torch.tensor([h])})[0, 0]
        torch.testing.assert_close(ours, tvf.adjust_hue(x[0, 0], h), rtol=0, atol=1e-5)
    for name, fn in (("contrast", tvf.adjust_contrast), ("saturation", tvf.adjust_saturation), ("brightness", tvf.adjust_brightness)):
        kw = {"brightness": 0, "contrast": 0, "saturation": 0, "hue": 0, name: 0.5}
        ours = jitter(**kw).apply(x, {name: torch.tensor([1.4])})[0, 0]
        torch.testing.assert_close(ours, fn(x[0, 0], 1.4), rtol=0, atol=1e-4)  # torchvision's luma red weight is 0.2989


def test_jitter_refuses_frames_outside_unit_range():
    with pytest.raises(ValueError, match=r"frames in \[0, 1\], got values in \[0, 255\]"):
        jitter()(torch.full((1, 1, 3, 2, 2), 255.0).index_fill_(-1, torch.tensor([0]), 0.0))
