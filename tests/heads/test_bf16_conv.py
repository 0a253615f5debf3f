"""The bf16-weight convolutions of batch-1 CPU inference: a stated tolerance from the fp32 layers, never stale,
never on outside their switch, and the head using them only where bf16 is native."""

from __future__ import annotations

import copy
import threading

import pytest
import torch
from torch import nn

import soundact.heads.bf16_conv as bf16_conv
import soundact.heads.diffusion_unet as diffusion_unet
from soundact.heads.bf16_conv import PackableConv1d, PackableConvTranspose1d, bf16_weights
from soundact.heads.diffusion_unet import DiffusionUnetHead, DiffusionUnetParams

# inputs and weights rounded to bf16 (8 significant bits), products accumulated in fp32: a few 2**-8 relative
LAYER_TOL = 1e-2


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return ((a - b).norm() / b.norm()).item()


@pytest.fixture
def pack_everything(monkeypatch):
    """Small layers take the bf16 path too, so the tests stay fast."""
    monkeypatch.setattr(bf16_conv, "MIN_PACKED_NUMEL", 0)


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize(
    "kwargs",
    [
        dict(in_channels=24, out_channels=40, kernel_size=5, padding=2),
        dict(in_channels=24, out_channels=24, kernel_size=3, stride=2, padding=1),
        dict(in_channels=24, out_channels=16, kernel_size=1),
        dict(in_channels=16, out_channels=16, kernel_size=3, padding=2, dilation=2, bias=False),
    ],
)
@torch.no_grad()
def test_conv_matches_the_fp32_layer(pack_everything, kwargs, batch):
    torch.manual_seed(0)
    layer = PackableConv1d(**kwargs)
    reference = nn.Conv1d(**kwargs)
    reference.load_state_dict(layer.state_dict())  # same parameters, same state dict keys
    x = torch.randn(batch, kwargs["in_channels"], 16)
    with bf16_weights():
        out = layer(x)
    ref = reference(x)
    assert out.shape == ref.shape and out.dtype == torch.float32
    assert layer._packed.value is not None, "the bf16 path did not run"
    assert _rel(out, ref) < LAYER_TOL


@pytest.mark.parametrize("batch", [1, 2])
@torch.no_grad()
def test_transposed_conv_matches_the_fp32_layer(pack_everything, batch):
    torch.manual_seed(0)
    layer = PackableConvTranspose1d(32, 24, 4, stride=2, padding=1)
    reference = nn.ConvTranspose1d(32, 24, 4, stride=2, padding=1)
    reference.load_state_dict(layer.state_dict())
    x = torch.randn(batch, 32, 8)
    with bf16_weights():
        out = layer(x)
    assert layer._packed.value is not None
    assert out.shape == reference(x).shape == (batch, 24, 16)
    assert _rel(out, reference(x)) < LAYER_TOL


def test_plain_conv_outside_the_switch_with_autograd_or_small_weights():
    torch.manual_seed(0)
    layer = PackableConv1d(8, 8, 3, padding=1)
    x = torch.randn(1, 8, 16)
    expected = layer._conv_forward(x, layer.weight, layer.bias)
    with torch.no_grad():
        assert torch.equal(layer(x), expected)  # switch off
        with bf16_weights():
            assert torch.equal(layer(x), expected)  # under MIN_PACKED_NUMEL weights
    bf16_conv_min = bf16_conv.MIN_PACKED_NUMEL
    try:
        bf16_conv.MIN_PACKED_NUMEL = 0
        with bf16_weights():
            out = layer(x)  # autograd on: the plain convolution, so training is never affected
            assert out.requires_grad and torch.equal(out, expected)
    finally:
        bf16_conv.MIN_PACKED_NUMEL = bf16_conv_min
    assert layer._packed.value is None


@torch.no_grad()
def test_a_changed_weight_is_repacked(pack_everything):
    torch.manual_seed(0)
    layer = PackableConv1d(8, 8, 3, padding=1)
    x = torch.randn(1, 8, 16)
    with bf16_weights():
        before = layer(x)
        layer.weight.mul_(-1.0)  # in place, as an optimizer step or an EMA update
        after = layer(x)
        layer.load_state_dict({"weight": 2 * layer.weight, "bias": layer.bias})
        loaded = layer(x)
    plain = layer._conv_forward(x, layer.weight, layer.bias)
    assert _rel(after - layer.bias[None, :, None], -(before - layer.bias[None, :, None])) < 1e-6
    assert _rel(loaded, plain) < LAYER_TOL


@torch.no_grad()
def test_a_copy_packs_its_own_weights(pack_everything):
    layer = PackableConv1d(8, 8, 3, padding=1)
    x = torch.randn(1, 8, 16)
    with bf16_weights():
        layer(x)
        twin = copy.deepcopy(layer)
        assert twin._packed.value is None  # nothing carried over from the original
        twin.weight.zero_()
        assert torch.allclose(twin(x), twin.bias[None, :, None].expand(1, 8, 16))
        assert layer(x).abs().sum() > 0  # the original still uses its own copy


@torch.no_grad()
def test_the_switch_is_per_thread(pack_everything):
    layer = PackableConv1d(8, 8, 3, padding=1)
    x = torch.randn(1, 8, 16)
    seen: list[bool] = []

    def other_thread() -> None:
        with torch.no_grad():
            seen.append(torch.equal(layer(x), layer._conv_forward(x, layer.weight, layer.bias)))

    with bf16_weights():
        worker = threading.Thread(target=other_thread)
        worker.start()
        worker.join()
    assert seen == [True]
    assert layer._packed.value is None


SMALL = dict(down_dims=[16, 32], n_groups=4, step_embed_dim=16, num_train_timesteps=20, num_inference_steps=4)


def _head() -> DiffusionUnetHead:
    torch.manual_seed(0)
    head = DiffusionUnetHead(DiffusionUnetParams(**SMALL), action_dim=2, horizon=8, cond_dim=5)
    with torch.no_grad():
        for p in head.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return head.eval()


def _packed_layers(head: DiffusionUnetHead) -> int:
    return sum(1 for m in head.modules() if getattr(m, "_packed", None) is not None and m._packed.value is not None)


@pytest.mark.parametrize("native", [True, False])
def test_the_head_uses_bf16_weights_only_where_bf16_is_native(pack_everything, monkeypatch, native):
    """Trajectory tolerance stated: 0.05 absolute on actions normalised to [-1, 1], after every step's rounding."""
    monkeypatch.setattr(diffusion_unet, "_cpu_has_native_bf16", lambda: native)
    head = _head()
    cond = torch.randn(1, 5)
    reference = head.sample(cond, torch.Generator().manual_seed(0))
    assert _packed_layers(head) == 0  # fp32 precision: nothing packed
    with torch.autocast("cpu", dtype=torch.bfloat16):
        fast = head.sample(cond, torch.Generator().manual_seed(0))
    assert fast.dtype == torch.float32
    if native:
        assert _packed_layers(head) > 0
        assert (fast - reference).abs().max().item() < 0.05
    else:
        assert _packed_layers(head) == 0  # an emulating CPU keeps the whole loop in fp32
        assert torch.equal(fast, reference)


def test_the_head_switch_turns_the_fast_path_off(pack_everything, monkeypatch):
    monkeypatch.setattr(diffusion_unet, "_cpu_has_native_bf16", lambda: True)
    head = _head()
    head.bf16_conv_weights = False
    cond = torch.randn(1, 5)
    reference = head.sample(cond, torch.Generator().manual_seed(0))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = head.sample(cond, torch.Generator().manual_seed(0))
    assert torch.equal(out, reference) and _packed_layers(head) == 0
