"""The 1-D conditional UNet on its own: shapes, padding, conditioning, construction errors."""

from __future__ import annotations

import pytest
import torch

from soundact.heads.unet1d import ConditionalUnet1D, SinusoidalStepEmbedding


def _net(**kw) -> ConditionalUnet1D:
    base = dict(input_dim=3, cond_dim=6, down_dims=[16, 32], kernel_size=3, n_groups=4, step_embed_dim=16)
    base.update(kw)
    return ConditionalUnet1D(**base)


@pytest.mark.parametrize("down_dims", [[16], [16, 32], [8, 16, 32], [8, 8, 16, 16]])
@pytest.mark.parametrize("horizon", [1, 5, 8, 16, 17])
def test_output_shape_any_horizon(down_dims, horizon):
    net = _net(down_dims=down_dims)
    x = torch.randn(2, horizon, 3)
    out = net(x, torch.tensor([0, 7]), torch.randn(2, 6))
    assert out.shape == x.shape
    assert torch.isfinite(out).all()


def test_length_multiple_counts_downsampling_levels():
    # the last level does not downsample: 3 levels halve the time axis twice
    assert _net(down_dims=[8, 16, 32]).length_multiple == 4
    assert _net(down_dims=[16]).length_multiple == 1


def test_padding_does_not_leak_across_batch_or_change_shape():
    net = _net(down_dims=[8, 16, 32]).eval()
    x = torch.randn(3, 6, 3)  # 6 is not a multiple of 4: padded to 8 inside
    steps, cond = torch.tensor([1, 2, 3]), torch.randn(3, 6)
    full = net(x, steps, cond)
    single = net(x[1:2], steps[1:2], cond[1:2])
    torch.testing.assert_close(full[1:2], single, atol=1e-5, rtol=1e-5)


def test_scalar_step_broadcasts():
    net = _net().eval()
    x, cond = torch.randn(2, 8, 3), torch.randn(2, 6)
    torch.testing.assert_close(net(x, 4, cond), net(x, torch.tensor([4, 4]), cond))


def test_conditioning_and_step_change_the_output():
    net = _net().eval()
    x, cond = torch.randn(2, 8, 3), torch.randn(2, 6)
    base = net(x, torch.tensor([3, 3]), cond)
    assert not torch.allclose(base, net(x, torch.tensor([3, 3]), cond + 1.0))
    assert not torch.allclose(base, net(x, torch.tensor([30, 30]), cond))


def test_step_embedding_distinct_and_float32():
    emb = SinusoidalStepEmbedding(16)(torch.arange(50))
    assert emb.shape == (50, 16) and emb.dtype == torch.float32
    # every step gets its own code
    d = torch.cdist(emb, emb) + torch.eye(50) * 10
    assert d.min() > 1e-3


def test_gradient_reaches_every_parameter():
    net = _net(down_dims=[8, 16, 32])
    net(torch.randn(2, 7, 3), torch.tensor([0, 9]), torch.randn(2, 6)).square().mean().backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing


def test_unconditional_unet_works():
    net = _net(cond_dim=0)
    assert net(torch.randn(2, 8, 3), 1).shape == (2, 8, 3)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(kernel_size=4), "kernel_size must be a positive odd"),
        (dict(down_dims=[]), "down_dims must be a non-empty"),
        (dict(down_dims=[16, 30]), r"n_groups \(4\) must divide .*\[30\]"),
        (dict(step_embed_dim=7), "even"),
        (dict(input_dim=0), "input_dim"),
    ],
)
def test_bad_construction_is_explained(kw, match):
    with pytest.raises(ValueError, match=match):
        _net(**kw)


def test_wrong_input_shapes_are_explained():
    net = _net()
    with pytest.raises(ValueError, match=r"\[B, T, 3\]"):
        net(torch.randn(2, 8, 4), 0, torch.randn(2, 6))
    with pytest.raises(ValueError, match=r"cond of shape \[2, 6\]"):
        net(torch.randn(2, 8, 3), 0, torch.randn(2, 5))
