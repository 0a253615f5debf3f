"""The example spec: usable by name from YAML, at paper scale and through the library's CPU profile."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from soundact.specs import SpecError, load_spec, read_yaml, resolve_spec
from soundact_binaural import BinauralCuesEncoder

SPEC = Path(__file__).resolve().parents[1] / "specs" / "ours_binaural.yaml"


@pytest.fixture(scope="module")
def ours(soundact_root):
    return soundact_root / "specs" / "ours.yaml"


@pytest.fixture(scope="module")
def cpu(soundact_root):
    return soundact_root / "specs" / "profiles" / "cpu.yaml"


def test_differs_from_ours_only_in_the_audio_encoder(ours):
    ours, mine = read_yaml(ours), read_yaml(SPEC)
    changed = {k for k in ours.keys() | mine.keys() if ours.get(k) != mine.get(k)}
    assert changed == {"name", "description", "audio_encoder"}
    assert mine["audio_encoder"]["name"] == "binaural_cues"


def test_validates_at_paper_scale():
    spec = load_spec(SPEC)
    assert spec.audio_encoder.name == "binaural_cues"
    params = spec.audio_encoder.params
    assert params["stft"]["n_fft"] == 512 and params["backbone"]["channels"] == [64, 128, 256, 512]
    assert "magnitude_floor" in params  # resolved: every default filled in


def test_cpu_profile_leaves_the_plugin_params_and_an_overlay_naming_it_reaches_them(cpu):
    # the library's CPU profile adjusts only the components it names: binaural_cues keeps its own size
    assert load_spec(SPEC, profile=cpu).audio_encoder.params["backbone"]["channels"] == [64, 128, 256, 512]
    small = {"components": {"binaural_cues": {"backbone": {"channels": [16, 32, 64, 128]}, "mlp_hidden": 128}}}
    params = load_spec(SPEC, cpu, small).audio_encoder.params
    assert params["backbone"]["channels"] == [16, 32, 64, 128] and params["mlp_hidden"] == 128
    assert params["ild_clip_db"] == 20.0  # the plugin's own params survive the overlay


def test_a_typo_in_a_plugin_param_names_the_field():
    data = read_yaml(SPEC)
    data["audio_encoder"]["params"]["ild_clip_bd"] = 12.0
    with pytest.raises(SpecError, match=r"audio_encoder\.params\.ild_clip_bd: unknown field\. Did you mean 'ild_clip_db'"):
        resolve_spec(data, "ours_binaural.yaml")


def _policy(spec):
    # imported here: the policy module pulls in the whole library (normaliser, heads, ...)
    from soundact.policy import SoundActPolicy

    return SoundActPolicy(spec)


def test_policy_builds_at_cpu_scale(cpu):
    spec = load_spec(SPEC, profile=cpu)
    policy = _policy(spec)
    assert isinstance(policy.audio, BinauralCuesEncoder)
    o = spec.observation
    tokens = policy.audio(torch.randn(2, o.audio_channels, o.audio_samples) * 0.1)
    assert tokens.shape == (2, 1, spec.width)


def test_policy_trains_through_the_plugin_encoder(cpu):
    # one optimisation step's worth: a finite loss and finite gradients reaching the plugin's parameters
    spec = load_spec(SPEC, profile=cpu)
    policy = _policy(spec)
    o, a, g = spec.observation, spec.action, torch.Generator().manual_seed(0)
    policy.normalizer.fit({"state": torch.randn(64, o.state_dim, generator=g),
                           "action": torch.randn(64, a.dim, generator=g)})
    batch = {
        "image": torch.rand(2, o.n_obs_steps, 3, o.image_size, o.image_size, generator=g),
        "audio": torch.randn(2, o.audio_channels, o.audio_samples, generator=g) * 0.1,
        "state": torch.randn(2, o.n_obs_steps, o.state_dim, generator=g),
        "action": torch.randn(2, a.horizon, a.dim, generator=g),
    }
    loss = policy.compute_loss(batch)
    assert torch.isfinite(loss)
    loss.backward()
    grads = [p.grad for p in policy.audio.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert any(g.abs().sum() > 0 for g in grads)


def test_policy_with_one_microphone_names_the_field(cpu):
    data = read_yaml(SPEC)
    data["observation"]["audio_channels"] = 1
    from soundact.specs import apply_profile

    spec = resolve_spec(apply_profile(data, read_yaml(cpu)), "ours_binaural.yaml")
    with pytest.raises(SpecError, match=(r"audio_encoder: binaural_cues needs 2 audio channels \(left, right\), "
                                         r"the spec's observation.audio_channels is 1")):
        _policy(spec)
