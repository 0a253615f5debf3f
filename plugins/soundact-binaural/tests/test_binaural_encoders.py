"""Shapes, gradients and the errors a user sees when the spec does not fit the encoders."""

from __future__ import annotations

import pytest
import torch

from soundact_binaural import BinauralCuesEncoder, GccPhatEncoder

RATE = 16000  # the sample rate of conftest's `build` fixture

ENCODERS = [BinauralCuesEncoder, GccPhatEncoder]


@pytest.mark.parametrize("cls", ENCODERS)
def test_output_shape_and_finite_gradients(cls, build, delayed_pair):
    enc = build(cls, out_dim=24)
    out = enc(delayed_pair(3, RATE, batch=3))
    assert out.shape == (3, 1, 24) and enc.n_tokens == 1
    out.square().mean().backward()
    for name, p in enc.named_parameters():
        assert p.grad is not None, f"{name} got no gradient"
        assert torch.isfinite(p.grad).all(), f"{name} has a non-finite gradient"
    assert any(p.grad.abs().sum() > 0 for p in enc.parameters())


@pytest.mark.parametrize("cls", ENCODERS)
def test_silence_is_finite(cls, build):
    out = build(cls)(torch.zeros(2, 2, RATE))
    assert torch.isfinite(out).all()


@pytest.mark.parametrize("cls", ENCODERS)
@pytest.mark.parametrize("channels", [1, 4])
def test_needs_exactly_two_channels(cls, channels, build):
    name = "binaural_cues" if cls is BinauralCuesEncoder else "gcc_phat"
    with pytest.raises(ValueError) as err:
        build(cls, channels=channels)
    assert str(err.value) == (
        f"{name} needs 2 audio channels (left, right), the spec's observation.audio_channels is {channels}"
    )


@pytest.mark.parametrize("cls", ENCODERS)
def test_refuses_a_mono_batch(cls, build):
    with pytest.raises(ValueError, match=r"expects audio \[batch, 2 channels, samples\], got \[2, 1, 16000\]"):
        build(cls)(torch.zeros(2, 1, RATE))


def test_window_too_short_is_a_clear_error(build):
    with pytest.raises(ValueError, match="gcc_phat needs at least 512 samples.*gives 300"):
        build(GccPhatEncoder, num_samples=300)
    with pytest.raises(ValueError, match="binaural_cues needs at least 257 samples.*gives 200"):
        build(BinauralCuesEncoder, num_samples=200)


def test_max_lag_must_fit_the_frame(build):
    with pytest.raises(ValueError, match=r"max_lag \(64\) must be smaller than frame_length \(64\)"):
        GccPhatEncoder.Params(frame_length=64, max_lag=64)
    with pytest.raises(ValueError, match="raise frame_length"):  # 1 m spacing: 47 lags at 16 kHz
        build(GccPhatEncoder, frame_length=32, mic_spacing_m=1.0)


def test_explicit_max_lag_wins(build, delayed_pair):
    enc = build(GccPhatEncoder, max_lag=3, num_samples=2000)
    assert enc.max_lag == 3
    assert enc.spectrogram(delayed_pair(1, 2000)).shape[-1] == 7
