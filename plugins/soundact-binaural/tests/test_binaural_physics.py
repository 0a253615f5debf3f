"""The features measure what they claim to: known delays and level differences come out where they should."""

from __future__ import annotations

import math

import pytest
import torch

from soundact_binaural import BinauralCuesEncoder, GccPhatEncoder, default_max_lag, gcc_lags, gcc_phat

RATE = 16000  # the sample rate of conftest's `build` fixture


# -- GCC-PHAT --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("delay", [-7, -3, -1, 0, 1, 4, 7])
def test_gcc_peak_is_the_imposed_delay(delay, delayed_pair):
    audio = delayed_pair(delay, 4000)
    cc = gcc_phat(audio[:, 0], audio[:, 1], max_lag=9)
    assert cc.shape == (2, (4000 - 512) // 160 + 1, 19)
    peak_per_frame = gcc_lags(9)[cc.argmax(dim=-1)]
    assert (peak_per_frame == delay).all(), peak_per_frame
    assert cc.max() <= 1.0 + 1e-5 and cc.amax(-1).min() > 0.9  # whitened: a near-perfect match scores ~1


def test_gcc_is_antisymmetric_under_channel_swap(delayed_pair):
    audio = delayed_pair(5, 4000)
    forward = gcc_phat(audio[:, 0], audio[:, 1], max_lag=9)
    swapped = gcc_phat(audio[:, 1], audio[:, 0], max_lag=9)
    torch.testing.assert_close(swapped, forward.flip(-1), atol=1e-5, rtol=0)


def test_gcc_ignores_gain_and_silence_is_zero(delayed_pair):
    audio = delayed_pair(2, 2000)
    a = gcc_phat(audio[:, 0], audio[:, 1], max_lag=4)
    b = gcc_phat(audio[:, 0] * 10.0, audio[:, 1] * 0.01, max_lag=4)  # PHAT discards magnitude
    torch.testing.assert_close(a, b, atol=1e-4, rtol=0)
    silent = gcc_phat(torch.zeros(1, 2000), torch.zeros(1, 2000), max_lag=4)
    assert torch.isfinite(silent).all() and silent.abs().max() == 0


def test_gcc_refuses_bad_arguments():
    x = torch.zeros(1, 600)
    with pytest.raises(ValueError, match="same shape"):
        gcc_phat(x, torch.zeros(1, 599), max_lag=4)
    with pytest.raises(ValueError, match="max_lag"):
        gcc_phat(x, x, max_lag=512, frame_length=512)
    with pytest.raises(ValueError, match="shorter than one frame"):
        gcc_phat(x, x, max_lag=4, frame_length=1024)


def test_default_max_lag_is_the_spacing_travel_time_plus_margin():
    # 0.15 m / 343 m/s = 437 us: 7.0 samples at 16 kHz, 21.0 at 48 kHz
    assert default_max_lag(16000) == 7 + 2
    assert default_max_lag(48000) == 21 + 2
    assert default_max_lag(16000, mic_spacing_m=0.30, margin=0) == 14


def test_encoder_frontend_sees_the_delay_in_the_right_column(build, delayed_pair):
    enc = build(GccPhatEncoder, num_samples=4000)
    assert enc.max_lag == default_max_lag(RATE)
    for delay in (-6, 6):
        image = enc.spectrogram(delayed_pair(delay, 4000))  # [B, 1, frames, lags]
        assert image.shape == (2, 1, enc.n_frames, 2 * enc.max_lag + 1)
        assert (image.mean(dim=2).argmax(dim=-1) - enc.max_lag == delay).all()


# -- ILD / IPD -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("louder", ["left", "right"])
def test_ild_sign_follows_the_louder_channel(louder, build, delayed_pair):
    enc = build(BinauralCuesEncoder)
    audio = delayed_pair(0, RATE)
    gain = torch.tensor([1.0, 0.5] if louder == "left" else [0.5, 1.0]).view(1, 2, 1)
    z = enc.frontend.stft(audio * gain)
    ild = enc.frontend.ild_db(z)
    expected = 20 * math.log10(2.0) * (1 if louder == "left" else -1)  # 6.02 dB
    assert abs(ild.median().item() - expected) < 0.2
    image = enc.spectrogram(audio * gain)  # channel 1: the clipped, scaled ILD the backbone sees
    assert (image[:, 1].median().sign().item()) == (1 if louder == "left" else -1)
    assert image[:, 1].abs().max() <= 1.0


def test_ild_is_clipped(build, delayed_pair):
    enc = build(BinauralCuesEncoder, ild_clip_db=10.0)
    audio = delayed_pair(0, RATE) * torch.tensor([1.0, 0.01]).view(1, 2, 1)  # 40 dB louder on the left
    ild = enc.spectrogram(audio)[:, 1]
    assert ild.max() == 1.0 and ild.median() == 1.0


def test_ipd_is_the_phase_of_the_delay(build):
    # a tone at FFT bin k with the right channel d samples late: angle(L conj R) = 2 pi k d / n_fft
    k, d, n_fft = 32, 2, 512
    enc = build(BinauralCuesEncoder, stft={"n_fft": n_fft, "win_length": 400, "hop_length": 160})
    t = torch.arange(RATE, dtype=torch.float32)

    def tone(shift):
        return torch.sin(2 * math.pi * k / n_fft * (t - shift))

    audio = torch.stack([tone(0), tone(d)]).unsqueeze(0)
    image = enc.spectrogram(audio)
    cos, sin = image[0, 2, k, 5:-5], image[0, 3, k, 5:-5]  # away from the padded edges
    phase = torch.atan2(sin, cos)
    torch.testing.assert_close(phase, torch.full_like(phase, 2 * math.pi * k * d / n_fft), atol=1e-3, rtol=0)
    torch.testing.assert_close(cos**2 + sin**2, torch.ones_like(cos), atol=1e-4, rtol=0)


def test_silence_gives_finite_neutral_cues(build):
    enc = build(BinauralCuesEncoder)
    image = enc.spectrogram(torch.zeros(1, 2, RATE))
    assert torch.isfinite(image).all()
    assert image[:, 1:].abs().max() == 0  # no level difference, no phase to report
