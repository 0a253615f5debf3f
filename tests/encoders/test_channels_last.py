"""CPU inference lays the ResNet encoders' convolutions out channels-last: same outputs, same checkpoints."""

from __future__ import annotations

import torch
from torch import nn

from helpers import tiny_spec
from soundact.benchmark.policy_bench import fitted_policy, random_batch
from soundact.checkpoint import load_policy, save_policy
from soundact.specs import load_spec


def _fitted(spec):
    return fitted_policy(spec).eval()


def _conv_layouts(module: nn.Module) -> set[bool]:
    return {m.weight.is_contiguous(memory_format=torch.channels_last) and not m.weight.is_contiguous()
            for m in module.modules() if isinstance(m, nn.Conv2d) and m.weight.shape[-1] > 1}


def _capability(monkeypatch, capability: str) -> None:
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: capability)


def test_load_policy_on_an_avx512_cpu_gives_channels_last_resnets_and_the_same_actions(tmp_path, monkeypatch):
    _capability(monkeypatch, "AVX512")  # where it was measured faster; the layout test runs on any CI CPU
    spec = tiny_spec()  # ResNet vision and spectrogram audio encoders
    policy = _fitted(spec)
    assert _conv_layouts(policy.vision) == {False} and _conv_layouts(policy.audio) == {False}
    obs = random_batch(spec, 2, seed=3)
    before = policy.predict_action_chunk(obs, generator=torch.Generator().manual_seed(0))
    path = save_policy(tmp_path / "model.safetensors", policy)

    loaded = load_policy(path)
    assert _conv_layouts(loaded.vision) == {True} and _conv_layouts(loaded.audio) == {True}
    after = loaded.predict_action_chunk(obs, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(after, before, rtol=1e-5, atol=1e-5)

    # saving the channels-last policy writes the same values, and they load back
    again = load_policy(save_policy(tmp_path / "again.safetensors", loaded))
    for (name, a), (_, b) in zip(policy.state_dict().items(), again.state_dict().items()):
        assert torch.equal(a, b), name


def test_an_encoder_that_does_not_ask_keeps_its_layout():
    spec = load_spec("ours", "cpu", "tiny", {"replace": {"resnet18": "small_vit"}},
                     "components.small_vit.embed_dim=24", "components.small_vit.num_heads=2")
    policy = _fitted(spec)
    changed = policy.channels_last_encoders()
    assert changed > 0  # the audio encoder's ResNet
    assert not type(policy.vision).channels_last_on_cpu
    assert all(m.weight.is_contiguous() for m in policy.vision.modules() if isinstance(m, nn.Conv2d))


def test_an_avx2_cpu_lays_them_out_channels_last_too(tmp_path, monkeypatch):
    _capability(monkeypatch, "AVX2")
    spec = tiny_spec()
    loaded = load_policy(save_policy(tmp_path / "model.safetensors", _fitted(spec)))
    assert _conv_layouts(loaded.vision) == {True} and _conv_layouts(loaded.audio) == {True}


def test_a_cpu_where_it_was_not_measured_keeps_the_default_layout(tmp_path, monkeypatch):
    _capability(monkeypatch, "DEFAULT")  # what torch reports on e.g. ARM without SVE
    spec = tiny_spec()
    loaded = load_policy(save_policy(tmp_path / "model.safetensors", _fitted(spec)))
    assert _conv_layouts(loaded.vision) == {False} and _conv_layouts(loaded.audio) == {False}
