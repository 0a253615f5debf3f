"""The packed-weight convolutions of batch-1 CPU inference (bf16 and int8): a stated tolerance from the fp32 layers,
never stale, never on outside their switch, and the head using bf16 only where it is native."""

from __future__ import annotations

import copy
import threading

import pytest
import torch
from torch import nn

import soundact.accel.packed_conv as cpu_weights
import soundact.heads.unet_head as unet_head
from soundact.accel.packed_conv import PackableConv1d, PackableConvTranspose1d, packed_weights
from soundact.heads.diffusion_unet import DiffusionUnetHead, DiffusionUnetParams

# relative error of one layer. bf16: inputs and weights rounded to 8 significant bits, products accumulated in
# fp32, a few 2**-8. int8: weights to 1/127 of each output row's largest, activations to 7 bits per call.
LAYER_TOL = {"bf16": 1e-2, "int8": 4e-2}
KINDS = ["bf16", "int8"]


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return ((a - b).norm() / b.norm()).item()


@pytest.fixture
def pack_everything(monkeypatch):
    """Small layers take the bf16 path too, so the tests stay fast."""
    monkeypatch.setattr(cpu_weights, "MIN_PACKED_NUMEL", 0)


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize(
    "kwargs",
    [
        dict(in_channels=24, out_channels=40, kernel_size=5, padding=2),
        dict(in_channels=24, out_channels=24, kernel_size=3, stride=2, padding=1),
        dict(in_channels=24, out_channels=16, kernel_size=1),
        dict(in_channels=16, out_channels=16, kernel_size=3, padding=1, bias=False),
    ],
)
@pytest.mark.parametrize("kind", KINDS)
@torch.no_grad()
def test_conv_matches_the_fp32_layer(pack_everything, kwargs, batch, kind):
    torch.manual_seed(0)
    layer = PackableConv1d(**kwargs)
    reference = nn.Conv1d(**kwargs)
    reference.load_state_dict(layer.state_dict())  # same parameters, same state dict keys
    x = torch.randn(batch, kwargs["in_channels"], 16)
    with packed_weights(kind):
        out = layer(x)
    ref = reference(x)
    assert out.shape == ref.shape and out.dtype == torch.float32
    assert kind in layer._packed.copies, f"the {kind} path did not run"
    assert _rel(out, ref) < LAYER_TOL[kind]


@pytest.mark.parametrize("batch", [1, 2])
@pytest.mark.parametrize("kind", KINDS)
@torch.no_grad()
def test_transposed_conv_matches_the_fp32_layer(pack_everything, batch, kind):
    torch.manual_seed(0)
    layer = PackableConvTranspose1d(32, 24, 4, stride=2, padding=1)
    reference = nn.ConvTranspose1d(32, 24, 4, stride=2, padding=1)
    reference.load_state_dict(layer.state_dict())
    x = torch.randn(batch, 32, 8)
    with packed_weights(kind):
        out = layer(x)
    assert kind in layer._packed.copies
    assert out.shape == reference(x).shape == (batch, 24, 16)
    assert _rel(out, reference(x)) < LAYER_TOL[kind]


def _native_int8() -> bool:
    from soundact.precision import native_int8_gemm

    return native_int8_gemm()[0]


@pytest.mark.skipif(not _native_int8(), reason="oneDNN's int8 GEMM needs AMX-INT8 or AVX512-VNNI")
@pytest.mark.parametrize("batch", [1, 2])
@torch.no_grad()
def test_the_graph_int8_path_matches_the_fp32_layers(batch):
    """What a compiled step runs for int8 (oneDNN, activations quantised in the graph), called eagerly here."""
    torch.manual_seed(0)
    for kwargs in (dict(in_channels=24, out_channels=40, kernel_size=5, padding=2),
                   dict(in_channels=24, out_channels=24, kernel_size=3, stride=2, padding=1),
                   dict(in_channels=24, out_channels=16, kernel_size=1)):
        layer = PackableConv1d(**kwargs)
        x = torch.randn(batch, 24, 16)
        assert _rel(layer._int8_graph_forward(x), layer._conv_forward(x, layer.weight, layer.bias)) < LAYER_TOL["int8"]
    up = PackableConvTranspose1d(32, 24, 4, stride=2, padding=1)
    x = torch.randn(batch, 32, 8)
    out = up._fold(up._int8_graph_cols(x), 8)
    assert out.shape == (batch, 24, 16)
    assert _rel(out, nn.functional.conv_transpose1d(x, up.weight, up.bias, stride=2, padding=1)) < LAYER_TOL["int8"]


@pytest.mark.skipif(not _native_int8(), reason="oneDNN's int8 GEMM needs AMX-INT8 or AVX512-VNNI")
@torch.no_grad()
def test_onednn_int8_mm_repacks_a_weight_changed_in_place():
    from soundact.accel.packed_conv import _int8_rows, _quantize_activations, onednn_int8_mm

    torch.manual_seed(0)
    x, w = torch.randn(16, 64), torch.randn(32, 64)
    rows, scale = _int8_rows(w)
    q, s = _quantize_activations(x)
    assert q.dtype == torch.uint8 and s.ndim == 0
    assert _rel(onednn_int8_mm(q, s, rows, scale), x @ w.T) < LAYER_TOL["int8"]
    rows.neg_()  # in place: a new version of the same tensor
    assert _rel(onednn_int8_mm(q, s, rows, scale), -(x @ w.T)) < LAYER_TOL["int8"]


def test_plain_conv_outside_the_switch_with_autograd_or_small_weights():
    torch.manual_seed(0)
    layer = PackableConv1d(8, 8, 3, padding=1)
    x = torch.randn(1, 8, 16)
    expected = layer._conv_forward(x, layer.weight, layer.bias)
    with torch.no_grad():
        assert torch.equal(layer(x), expected)  # switch off
        with packed_weights("bf16"):
            assert torch.equal(layer(x), expected)  # under MIN_PACKED_NUMEL weights
    smallest = cpu_weights.MIN_PACKED_NUMEL
    try:
        cpu_weights.MIN_PACKED_NUMEL = 0
        for kind in KINDS:
            with packed_weights(kind):
                out = layer(x)  # autograd on: the plain convolution, so training is never affected
                assert out.requires_grad and torch.equal(out, expected)
        dilated = PackableConv1d(8, 8, 3, padding=2, dilation=2)
        with torch.no_grad(), packed_weights("bf16"):  # a layout the packed path does not handle: plain
            assert torch.equal(dilated(x), dilated._conv_forward(x, dilated.weight, dilated.bias))
    finally:
        cpu_weights.MIN_PACKED_NUMEL = smallest
    assert not layer._packed and not dilated._packed


@pytest.mark.parametrize("kind", KINDS)
@torch.no_grad()
def test_a_changed_weight_is_repacked(pack_everything, kind):
    torch.manual_seed(0)
    layer = PackableConv1d(8, 8, 3, padding=1)
    x = torch.randn(1, 8, 16)
    with packed_weights(kind):
        before = layer(x)
        layer.weight.mul_(-1.0)  # in place, as an optimizer step or an EMA update
        after = layer(x)
        layer.load_state_dict({"weight": 2 * layer.weight, "bias": layer.bias})
        loaded = layer(x)
    plain = layer._conv_forward(x, layer.weight, layer.bias)
    assert _rel(after - layer.bias[None, :, None], -(before - layer.bias[None, :, None])) < LAYER_TOL[kind]
    assert _rel(loaded, plain) < LAYER_TOL[kind]


@torch.no_grad()
def test_a_copy_packs_its_own_weights(pack_everything):
    layer = PackableConv1d(8, 8, 3, padding=1)
    x = torch.randn(1, 8, 16)
    with packed_weights("bf16"):
        layer(x)
        twin = copy.deepcopy(layer)
        assert not twin._packed  # nothing carried over from the original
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

    with packed_weights("bf16"):
        worker = threading.Thread(target=other_thread)
        worker.start()
        worker.join()
    assert seen == [True]
    assert not layer._packed


SMALL = dict(down_dims=[16, 32], n_groups=4, step_embed_dim=16, num_train_timesteps=20, num_inference_steps=4)


def _head() -> DiffusionUnetHead:
    torch.manual_seed(0)
    head = DiffusionUnetHead(DiffusionUnetParams(**SMALL), action_dim=2, horizon=8, cond_dim=5)
    with torch.no_grad():
        for p in head.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return head.eval()


def _packed_layers(head: DiffusionUnetHead, kind: str = "bf16") -> int:
    return sum(1 for m in head.modules() if kind in getattr(getattr(m, "_packed", None), "copies", {}))


def _fp32_and_under_autocast(head: DiffusionUnetHead, autocast: bool = True, cpu_weights: str = "auto"):
    """(the fp32 trajectory, the same draw with ``cpu_weights`` under CPU bf16 autocast or not)."""
    cond = torch.randn(1, 5)
    reference = head.sample(cond, torch.Generator().manual_seed(0))
    assert _packed_layers(head) == 0 and _packed_layers(head, "int8") == 0  # fp32 precision: nothing packed
    head.cpu_weights = cpu_weights
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
        out = head.sample(cond, torch.Generator().manual_seed(0))
    assert out.dtype == torch.float32
    return reference, out


@pytest.mark.parametrize("native", [True, False])
def test_the_head_uses_bf16_weights_only_where_bf16_is_native(pack_everything, monkeypatch, native):
    """Trajectory tolerance stated: 0.05 absolute on actions normalised to [-1, 1], after every step's rounding."""
    monkeypatch.setattr(unet_head, "_cpu_has_native_bf16", lambda: native)
    head = _head()
    reference, fast = _fp32_and_under_autocast(head)
    if native:
        assert _packed_layers(head) > 0
        assert (fast - reference).abs().max().item() < 0.05
    else:
        assert _packed_layers(head) == 0  # an emulating CPU keeps the whole loop in fp32
        assert torch.equal(fast, reference)


def test_the_head_switch_turns_the_fast_path_off(pack_everything, monkeypatch):
    monkeypatch.setattr(unet_head, "_cpu_has_native_bf16", lambda: True)
    head = _head()
    reference, out = _fp32_and_under_autocast(head, cpu_weights="fp32")
    assert torch.equal(out, reference) and _packed_layers(head) == 0


@pytest.mark.parametrize("autocast", [False, True])
def test_the_head_on_int8_weights_when_asked(pack_everything, monkeypatch, autocast):
    """Opt-in on any CPU, under autocast or not. Trajectory tolerance stated: 0.1 absolute on actions in [-1, 1]."""
    monkeypatch.setattr(unet_head, "_cpu_has_native_bf16", lambda: False)
    head = _head()
    reference, out = _fp32_and_under_autocast(head, autocast, cpu_weights="int8")
    assert _packed_layers(head, "int8") > 0 and _packed_layers(head, "bf16") == 0
    assert 0 < (out - reference).abs().max().item() < 0.1


@torch.no_grad()
def test_int8_unavailable_falls_back_to_fp32_with_one_warning(pack_everything, monkeypatch, caplog):
    def no_engine(*args, **kwargs):
        raise RuntimeError("Didn't find engine for operation quantized::linear_prepack NoQEngine")

    monkeypatch.setattr(cpu_weights, "_int8_unavailable", None)
    monkeypatch.setattr(torch.ops.quantized, "linear_prepack", no_engine)
    layers = [PackableConv1d(8, 8, 3, padding=1), PackableConv1d(8, 8, 3, padding=1)]
    x = torch.randn(1, 8, 16)
    with caplog.at_level("WARNING", logger="soundact.accel.packed_conv"), packed_weights("int8"):
        outs = [layer(x) for layer in layers]
    for layer, out in zip(layers, outs):
        assert torch.equal(out, layer._conv_forward(x, layer.weight, layer.bias))
    warned = [r for r in caplog.records if "int8 head weights are unavailable" in r.getMessage()]
    assert len(warned) == 1 and "NoQEngine" in warned[0].getMessage()
