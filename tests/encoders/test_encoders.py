"""Encoders: shapes of every representation, the STFT for any size (hypothesis), local weights, no downloads."""

from __future__ import annotations

import logging

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from safetensors.torch import save_file

from soundact.encoders.audio.stft import StftParams, stft_shape
from soundact.encoders.weights import WeightsError
from soundact.registry import get_component

SMALL = {"backbone": {"channels": [8, 8, 16, 16]}, "mlp_hidden": 16}
CHANNELS = {"stft_magnitude": 2, "stft_mag_phase": 4, "mono": 1, "log_mel": 2}


def audio_encoder(name, num_samples=8000, **params):
    cls = get_component("audio_encoder", name)
    p = cls.Params.model_validate({**SMALL, **params})
    return cls(p, out_dim=24, sample_rate=16000, num_samples=num_samples, channels=2)


@settings(max_examples=25, deadline=None)
@given(
    samples=st.integers(400, 6000),
    n_fft=st.sampled_from([64, 128, 256, 512]),
    hop=st.integers(16, 400),
    window_frac=st.floats(0.3, 1.0),
    name=st.sampled_from(["stft_magnitude", "stft_mag_phase", "mono"]),
)
def test_stft_representations_have_the_predicted_shape(samples, n_fft, hop, window_frac, name):
    win = max(2, int(n_fft * window_frac))
    stft = {"n_fft": n_fft, "win_length": win, "hop_length": hop}
    enc = audio_encoder(name, num_samples=samples, stft=stft)
    spec = enc.spectrogram(torch.randn(2, 2, samples))
    bins, frames = stft_shape(samples, StftParams(**stft))
    assert spec.shape == (2, CHANNELS[name], bins, frames)
    assert bins == n_fft // 2 + 1 and frames == samples // hop + 1
    assert torch.isfinite(spec).all()


def test_the_papers_stft_gives_257_bins_by_201_frames():
    enc = audio_encoder("stft_magnitude", num_samples=32000)
    assert enc.spectrogram(torch.randn(1, 2, 32000)).shape == (1, 2, 257, 201)


def test_the_magnitude_is_the_complex_abs_of_torchaudios_spectrogram():
    import torchaudio

    audio = torch.randn(3, 2, 8000)
    audio[0, 1] = 0.0  # silence: a zero magnitude, no NaN
    enc = audio_encoder("stft_magnitude", stft={"compression": "none"})
    p = StftParams()
    want = torchaudio.transforms.Spectrogram(n_fft=p.n_fft, win_length=p.win_length, hop_length=p.hop_length,
                                             power=None)(audio).abs()
    got = enc.spectrogram(audio)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    assert (got[0, 1] == 0).all()


def test_log_mel_shape_and_finite_on_silence():
    enc = audio_encoder("log_mel", num_samples=8000, mel={"n_mels": 32})
    spec = enc.spectrogram(torch.zeros(3, 2, 8000))
    assert spec.shape == (3, 2, 32, 8000 // 160 + 1) and torch.isfinite(spec).all()


def test_magnitude_keeps_the_louder_channel_louder():
    enc = audio_encoder("stft_magnitude")
    t = torch.arange(8000) / 16000
    tone = torch.sin(2 * torch.pi * 1000 * t)
    spec = enc.spectrogram(torch.stack([tone, 0.25 * tone])[None])
    ratio = torch.expm1(spec[0, 0]).sum() / torch.expm1(spec[0, 1]).sum()  # undo log1p: magnitudes
    assert torch.isclose(ratio, torch.tensor(4.0), rtol=1e-4)


@pytest.mark.parametrize("source, expect", [("left", 0), ("right", 1)])
def test_mono_hears_one_channel(source, expect):
    enc = audio_encoder("mono", source=source)
    x = torch.zeros(1, 2, 8000)
    x[0, expect] = torch.randn(8000)
    assert enc.spectrogram(x).abs().sum() > 0
    x2 = torch.zeros(1, 2, 8000)
    x2[0, 1 - expect] = torch.randn(8000)
    assert enc.spectrogram(x2).abs().sum() == 0


@pytest.mark.parametrize("name", sorted(CHANNELS))
def test_audio_encoders_give_one_token_of_the_policy_width(name):
    out = audio_encoder(name)(torch.randn(2, 2, 8000))
    assert out.shape == (2, 1, 24) and torch.isfinite(out).all()


def test_input_pool_shrinks_the_spectrogram_for_the_backbone():
    enc = audio_encoder("stft_magnitude", input_pool=[2, 2])
    assert enc.pool(enc.spectrogram(torch.randn(1, 2, 8000))).shape == (1, 2, 129, 26)


def test_groupnorm_is_the_default_and_batchnorm_an_option():
    gn = audio_encoder("stft_magnitude")
    bn = audio_encoder("stft_magnitude", backbone={"channels": [8, 8, 16, 16], "norm": "batch"})
    assert any(isinstance(m, torch.nn.GroupNorm) for m in gn.modules())
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in gn.modules())
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in bn.modules())


def _vision(name, **params):
    cls = get_component("vision_encoder", name)
    return cls(cls.Params.model_validate(params), out_dim=24, image_size=32, n_frames=2)


def test_small_vision_encoders_give_one_token_per_frame():
    for enc in (_vision("resnet18", backbone={"channels": [8, 8, 16, 16]}), _vision("small_vit", embed_dim=48)):
        assert enc(torch.rand(3, 2, 3, 32, 32)).shape == (3, 2, 24)


def test_resnet_weights_load_from_a_local_file_and_a_bad_file_is_explained(tmp_path):
    enc = _vision("resnet18", backbone={"channels": [8, 8, 16, 16]})
    sd = {k: torch.full_like(v, 0.5) for k, v in enc.backbone.state_dict().items()}
    save_file(sd, str(tmp_path / "r.safetensors"))
    loaded = _vision("resnet18", backbone={"channels": [8, 8, 16, 16]}, weights=str(tmp_path / "r.safetensors"))
    assert torch.all(loaded.backbone.conv1.weight == 0.5)
    with pytest.raises(WeightsError, match="does not exist"):
        _vision("resnet18", weights=str(tmp_path / "absent.safetensors"))
    with pytest.raises(WeightsError, match="does not fit the architecture"):  # a 64-wide file for an 8-wide net
        wide = _vision("resnet18")
        save_file(dict(wide.backbone.state_dict()), str(tmp_path / "wide.safetensors"))
        _vision("resnet18", backbone={"channels": [8, 8, 16, 16]}, weights=str(tmp_path / "wide.safetensors"))


@pytest.mark.parametrize("backend", ["timm", "open_clip"])
def test_clip_vit_gives_the_768_cls_token_and_says_it_is_random(backend, caplog):
    if backend == "open_clip":
        pytest.importorskip("open_clip")
    cls = get_component("vision_encoder", "clip_vit")
    with caplog.at_level(logging.INFO):
        enc = cls(cls.Params(backend=backend), out_dim=768, image_size=32, n_frames=2)
    assert "randomly initialised" in caplog.text
    assert isinstance(enc.project, torch.nn.Identity) and enc.vit.num_features == 768
    assert enc(torch.rand(1, 2, 3, 32, 32)).shape == (1, 2, 768)


def test_clip_vit_loads_local_timm_weights(tmp_path):
    cls = get_component("vision_encoder", "clip_vit")
    enc = cls(cls.Params(), out_dim=768, image_size=32, n_frames=1)
    sd = {k: v + 1.0 for k, v in enc.vit.state_dict().items()}
    save_file(sd, str(tmp_path / "vit.safetensors"))
    again = cls(cls.Params(weights=str(tmp_path / "vit.safetensors")), out_dim=768, image_size=32, n_frames=1)
    assert torch.allclose(again.vit.cls_token, enc.vit.cls_token + 1.0)
