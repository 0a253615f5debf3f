"""Soft inpainting of a prefix in both UNet heads (what real-time chunking's soft mask uses): a weight of 1 keeps a
step exactly, 0 leaves the sample as if no prefix were given, a weight between pulls the step towards the prefix
without pinning it; bad weights are refused with what was wrong."""

from __future__ import annotations

import pytest
import torch

from soundact.heads.diffusion_unet import DiffusionUnetHead
from soundact.heads.flow_unet import FlowUnetHead
from soundact.heads.unet_head import blend_prefix, per_step_weight

SMALL = {"down_dims": [16, 32], "n_groups": 4, "step_embed_dim": 16}
HEADS = {
    "flow_euler": (FlowUnetHead, {**SMALL, "num_inference_steps": 3}),
    "flow_midpoint": (FlowUnetHead, {**SMALL, "num_inference_steps": 2, "solver": "midpoint"}),
    "ddim": (DiffusionUnetHead, {**SMALL, "num_inference_steps": 4}),
    "dpm_solver": (DiffusionUnetHead, {**SMALL, "num_inference_steps": 4, "scheduler": "dpm_solver"}),
}


def _head(name):
    cls, params = HEADS[name]
    torch.manual_seed(0)
    return cls(params, action_dim=2, horizon=8, cond_dim=5).eval()


def _gen():
    return torch.Generator().manual_seed(7)


@pytest.mark.parametrize("name", list(HEADS))
def test_weights_of_one_are_hard_inpainting_and_of_zero_no_prefix(name):
    head, cond = _head(name), torch.randn(2, 5)
    prefix = 0.5 * torch.rand(2, 5, 2) - 0.25
    hard = head.sample(cond, _gen(), prefix=prefix)
    torch.testing.assert_close(head.sample(cond, _gen(), prefix=prefix, prefix_weight=torch.ones(5)), hard,
                               atol=0, rtol=0)
    free = head.sample(cond, _gen())
    torch.testing.assert_close(head.sample(cond, _gen(), prefix=prefix, prefix_weight=torch.zeros(5)), free,
                               atol=0, rtol=0)


@pytest.mark.parametrize("name", list(HEADS))
def test_a_soft_weight_pulls_towards_the_prefix_without_pinning_it(name):
    head, cond = _head(name), torch.randn(4, 5)
    prefix = 0.5 * torch.rand(4, 6, 2) - 0.25
    weight = torch.tensor([1.0, 1.0, 0.9, 0.9, 0.9, 0.9])
    out = head.sample(cond, _gen(), prefix=prefix, prefix_weight=weight)
    free = head.sample(cond, _gen())
    torch.testing.assert_close(out[:, :2], prefix[:, :2], atol=0, rtol=0)  # the kept steps, exactly
    soft_gap = (out[:, 2:6] - prefix[:, 2:6]).abs()
    free_gap = (free[:, 2:6] - prefix[:, 2:6]).abs()
    assert soft_gap.mean() < 0.5 * free_gap.mean()
    assert soft_gap.max() > 1e-4  # followed, not copied


def test_blend_prefix_is_the_weighted_mean_of_the_steps_it_covers():
    x, target = torch.zeros(1, 4, 2), torch.ones(1, 2, 2)
    out = blend_prefix(x, target, torch.tensor([1.0, 0.25]))
    assert out[0, :, 0].tolist() == [1.0, 0.25, 0.0, 0.0]
    assert blend_prefix(x, target, None)[0, :, 1].tolist() == [1.0, 1.0, 0.0, 0.0]
    assert x.abs().sum() == 0  # the input is not changed in place


@pytest.mark.parametrize("name", ["flow_euler", "ddim"])
def test_bad_weights_are_refused(name):
    head, cond, prefix = _head(name), torch.randn(2, 5), torch.zeros(2, 3, 2)
    with pytest.raises(ValueError, match=r"prefix_weight must have shape \[d = 3\].*got \[2\]"):
        head.sample(cond, prefix=prefix, prefix_weight=torch.ones(2))
    for bad in ([1.0, 1.5, 0.0], [1.0, -0.1, 0.0], [1.0, float("nan"), 0.0]):
        with pytest.raises(ValueError, match=r"prefix_weight must lie in \[0, 1\]"):
            head.sample(cond, prefix=prefix, prefix_weight=torch.tensor(bad))
    with pytest.raises(ValueError, match="prefix_weight was given without a prefix"):
        head.sample(cond, prefix_weight=torch.ones(3))


def test_per_step_weights_compound_to_the_weight_asked_for():
    w = torch.tensor([1.0, 0.9, 0.5, 0.1, 0.0])
    for blends in (1, 2, 4, 16):
        step = per_step_weight(w, blends)
        x, target = torch.zeros(1, 5, 1), torch.ones(1, 5, 1)
        for _ in range(blends):  # blending a fixed sample towards a fixed target, once per solver step
            x = blend_prefix(x, target, step)
        torch.testing.assert_close(x[0, :, 0], w)
    assert per_step_weight(None, 4) is None
