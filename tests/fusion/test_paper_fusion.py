"""The paper's fusion layout: one 2 x width token per modality, one post-norm layer, joined -> width."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from helpers import CPU_PROFILE, SPECS
from soundact.fusion.paper_attention import PaperAttentionFusion, PaperAttentionParams
from soundact.policy import SoundActPolicy
from soundact.specs import SpecError, load_spec

W = 16


def build(ids, **params):
    return PaperAttentionFusion(PaperAttentionParams(heads=2, **params), width=W, n_tokens=len(ids), n_modalities=2,
                                modality_ids=ids)


def test_two_frames_are_joined_as_they_are_and_audio_is_projected():
    f = build((0, 0, 1))
    assert isinstance(f.project[0], nn.Identity)  # vision: the two [CLS] tokens side by side, no projection
    assert isinstance(f.project[1], nn.Linear) and f.project[1].in_features == W and f.project[1].out_features == 2 * W
    layer = f.encoder.layers[0]
    assert layer.self_attn.embed_dim == 2 * W and layer.self_attn.num_heads == 2 and not layer.norm_first
    assert len(f.encoder.layers) == 1
    assert f.out.in_features == 4 * W and f.out.out_features == W
    x = torch.randn(3, 3, W)
    y = f(x, torch.tensor([0, 0, 1]))
    assert y.shape == (3, W)
    # the frames are joined in order: swapping them changes the fused vector (a mean or sum would not)
    assert not torch.allclose(f(x[:, [1, 0, 2]], torch.tensor([0, 0, 1])), y)


def test_one_modality_keeps_the_layout_with_one_token():
    v = build((0, 0))
    assert len(v.project) == 1 and isinstance(v.project[0], nn.Identity) and v.out.in_features == 2 * W
    a = build((1,))
    assert isinstance(a.project[0], nn.Linear) and a.out.in_features == 2 * W
    assert a(torch.randn(2, 1, W), torch.tensor([1])).shape == (2, W)


def test_bad_sizes_are_refused_naming_the_field():
    with pytest.raises(ValueError, match=r"fusion.params.heads \(3\) must divide 2 x the policy width \(32\)"):
        PaperAttentionFusion(PaperAttentionParams(heads=3), width=W, n_tokens=3, n_modalities=2, modality_ids=(0, 0, 1))
    with pytest.raises(ValueError, match="must be built with modality_ids"):
        PaperAttentionFusion(PaperAttentionParams(heads=2), width=W, n_tokens=3, n_modalities=2)


def test_the_policy_builds_it_with_the_token_layout_and_a_bad_head_count_is_a_spec_error():
    spec = load_spec(SPECS / "ours.yaml", profile=CPU_PROFILE)
    assert spec.fusion.name == "paper_attention"
    policy = SoundActPolicy(spec)
    assert isinstance(policy.fusion, PaperAttentionFusion)
    assert [len(i) for i in policy.fusion._index] == [2, 1]  # two frames, one audio token
    bad = spec.model_copy(update={"fusion": spec.fusion.model_copy(update={"params": {**spec.fusion.params, "heads": 3}})})
    with pytest.raises(SpecError, match="heads"):
        SoundActPolicy(bad)


def test_the_paper_specs_use_it_and_ours_tokens_keeps_the_token_fusion():
    for name in ("ours", "audio_only", "vision_only", "av_mono", "log_mel", "mag_phase_4ch", "no_audio_aug",
                 "background_aug", "spatial_aug"):
        assert load_spec(SPECS / f"{name}.yaml").fusion.name == "paper_attention", name
    assert load_spec(SPECS / "ours_tokens.yaml").fusion.name == "attention"
    assert load_spec(SPECS / "av_mono.yaml").audio_encoder.params["source"] == "left"
