"""The MLP regression head."""

from __future__ import annotations

import pytest
import torch
from pydantic import ValidationError

from soundact.heads.mlp import MlpHead, MlpParams
from soundact.registry import get_component


def _head(action_dim=2, horizon=8, cond_dim=5, **params) -> MlpHead:
    torch.manual_seed(0)
    params = MlpParams(**{"hidden_dims": [32, 32], **params})
    return MlpHead(params, action_dim=action_dim, horizon=horizon, cond_dim=cond_dim)


def test_registered_with_defaults():
    assert get_component("head", "mlp") is MlpHead
    p = MlpParams()
    assert (p.hidden_dims, p.activation, p.dropout, p.layer_norm) == ([512, 512], "mish", 0.0, False)


@pytest.mark.parametrize("hidden_dims", [[], [16], [32, 16, 8]])
@pytest.mark.parametrize("action_dim, horizon", [(1, 1), (3, 16), (7, 5)])
def test_shapes_loss_and_gradients(hidden_dims, action_dim, horizon):
    head = _head(action_dim=action_dim, horizon=horizon, hidden_dims=hidden_dims, layer_norm=bool(hidden_dims))
    cond = torch.randn(4, 5)
    assert head.sample(cond).shape == (4, horizon, action_dim)
    loss = head.compute_loss(cond, torch.rand(4, horizon, action_dim))
    assert loss.ndim == 0 and torch.isfinite(loss)
    loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in head.parameters())
    # layers as asked: one linear per hidden width plus the output
    assert sum(isinstance(m, torch.nn.Linear) for m in head.modules()) == len(hidden_dims) + 1


@pytest.mark.parametrize("activation", ["relu", "gelu", "mish", "silu", "tanh"])
def test_activation_is_used(activation):
    head = _head(activation=activation)
    names = {type(m).__name__.lower() for m in head.modules()}
    assert activation in names


def test_sample_is_deterministic_and_ignores_the_generator():
    head = _head(dropout=0.5)
    cond = torch.randn(3, 5)
    a = head.sample(cond, torch.Generator().manual_seed(0))
    b = head.sample(cond, torch.Generator().manual_seed(1))
    torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_dropout_only_in_training():
    head = _head(dropout=0.5).train()
    cond = torch.randn(3, 5)
    assert not torch.allclose(head(cond), head(cond))
    head.eval()
    torch.testing.assert_close(head(cond), head(cond))


def test_bf16_autocast():
    head = _head()
    with torch.autocast(device_type="cpu", dtype=torch.bfloat16):
        loss = head.compute_loss(torch.randn(4, 5), torch.rand(4, 8, 2))
        out = head.sample(torch.randn(4, 5))
    assert loss.dtype == torch.float32 and torch.isfinite(loss)
    assert out.dtype == torch.float32


@pytest.mark.parametrize(
    "params, field, match",
    [
        (dict(hidden_dims=[32, 0]), "hidden_dims", "entries must be positive widths"),
        (dict(dropout=1.0), "dropout", "less than 1"),
        (dict(dropout=-0.1), "dropout", "greater than or equal to 0"),
        (dict(activation="swish"), "activation", "'relu', 'gelu', 'mish', 'silu' or 'tanh'"),
        (dict(hidden=[32]), "hidden", "Extra inputs are not permitted"),
    ],
)
def test_invalid_params_are_explained(params, field, match):
    with pytest.raises(ValidationError, match=match) as info:
        MlpParams(**params)
    assert info.value.errors()[0]["loc"][0] == field


def test_wrong_shapes_are_explained():
    head = _head()
    with pytest.raises(ValueError, match=r"cond must have shape \[B, 5\]"):
        head.sample(torch.randn(2, 4))
    with pytest.raises(ValueError, match=r"actions must have shape \[2, 8, 2\]"):
        head.compute_loss(torch.randn(2, 5), torch.rand(2, 8, 1))
    with pytest.raises(ValueError, match="cond_dim must be an int >= 1"):
        MlpHead(MlpParams(), action_dim=2, horizon=8, cond_dim=0)


def test_overfits_a_conditional_trajectory():
    head = _head(action_dim=2, horizon=8, cond_dim=4)
    t = torch.linspace(0, 1, 8)
    one = torch.stack([0.8 * torch.sin(3 * t), 0.5 - t], dim=-1)
    targets, conds = torch.stack([one, -one]), torch.eye(2, 4)
    untrained = float(((head.sample(conds) - targets) ** 2).mean())
    opt = torch.optim.Adam(head.parameters(), lr=1e-2)
    for _ in range(200):
        loss = head.compute_loss(conds, targets)
        opt.zero_grad()
        loss.backward()
        opt.step()
    trained = float(((head.sample(conds) - targets) ** 2).mean())
    assert trained < 1e-3 < untrained, (untrained, trained)
