"""Convolutions that run batch-1 CPU inference on a packed bf16 or int8 copy of their weights.

Why: at batch 1 the UNet's convolutions see 4 to 16 time steps, so each is a matrix-vector-like product bound by
reading its weights. oneDNN's bf16 convolution can be *slower* than its fp32 one at these lengths, but the same
product written as im2col plus one bf16 GEMM reads half the bytes and is faster than both (measurements:
docs/performance.md, "Where the CPU defaults come from"). int8 weights (symmetric, one scale per output channel;
activations quantised per call by fbgemm's dynamic linear) read a quarter.

A layer keeps such a copy, laid out as the GEMM wants it, and uses it where the caller turns it on with
:func:`packed_weights`; everywhere else (training, fp32 inference, autograd) it is a plain ``nn.Conv1d`` or
``nn.ConvTranspose1d`` with the same parameters and state dict.

The copy is rebuilt whenever the weight changes: it is keyed on the weight's storage and its in-place version
counter, which optimizer steps, EMA updates and ``load_state_dict`` all bump. Layers too small to gain (under
:data:`MIN_PACKED_NUMEL` weights) stay in fp32: there the casts cost more than the bytes saved.

Inside a ``torch.compile`` graph the context variable and the staleness check cannot be traced, so a compiled
caller first calls :func:`prepare_for_graph` eagerly: it brings every copy up to date (in place, so the graph's
input keeps its identity) and stores the kind on each layer, where the graph reads it as a constant. The bf16
copies are then ordinary inputs of the graph, and inductor fuses the casts, GroupNorm and Mish around each GEMM.

fbgemm's packed int8 weight is an opaque object a graph cannot take, so inside a graph int8 runs on oneDNN's int8
GEMM instead, where the CPU has int8 instructions (AMX-INT8 or AVX512-VNNI; :func:`~soundact.precision.native_int8_gemm`):
the graph quantises each layer's input itself (symmetric, one scale per call, fused with the GroupNorm and Mish
before it) and calls :func:`onednn_int8_mm`, a custom op around the GEMM. Its packed weight is built once per
weight version, outside the graph.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import warnings
import weakref
from collections.abc import Callable, Iterator
from contextvars import ContextVar
from typing import Any, Literal, cast

import torch
import torch.nn.functional as F
from torch import nn

PackedKind = Literal["bf16", "int8"]

# eagerly, a packed copy pays only for large layers: the casts and the im2col cost more than the bytes saved on
# small ones, and the gain grows with the layer. The line sits above the 256-channel kernel-5 layers (328 k
# weights), so the CPU profile's head (at most 328 k per layer) keeps its exact fp32 numbers
# (measurements: docs/performance.md, "Where the CPU defaults come from")
MIN_PACKED_NUMEL = 1 << 19
# inside a compiled graph the casts and the im2col are fused with their neighbours, so the small layers gain too
# and every layer takes its copy (measurements: docs/performance.md, "Where the CPU defaults come from")
MIN_GRAPH_PACKED_NUMEL = 0

log = logging.getLogger(__name__)
_int8_unavailable: str | None = None  # why this torch cannot pack int8 weights, once found

_KIND: ContextVar[PackedKind | None] = ContextVar("soundact_packed_conv_weights", default=None)


@contextlib.contextmanager
def packed_weights(kind: PackedKind | None) -> Iterator[None]:
    """Within this block, in this thread only, the layers here run on their ``kind`` weight copy (``None``: the
    plain layers). Inference only: with autograd on they stay plain convolutions."""
    token = _KIND.set(kind)
    try:
        yield
    finally:
        _KIND.reset(token)


def _packable(layer: nn.Conv1d | nn.ConvTranspose1d, in_graph: bool = False) -> bool:
    """Whether the layer has a packed path: large enough (eagerly, or inside a compiled graph), and a plain
    convolution."""
    return (
        layer.weight.numel() >= (MIN_GRAPH_PACKED_NUMEL if in_graph else MIN_PACKED_NUMEL)
        and layer.groups == 1
        and layer.padding_mode == "zeros"
        and isinstance(layer.padding, tuple)
        and layer.dilation == (1,)
    )


def _packed_kind(layer: PackableConv1d | PackableConvTranspose1d, x: torch.Tensor) -> PackedKind | None:
    # in a graph being compiled, the kind prepare_for_graph stored (a constant of the graph); eagerly, the caller's
    in_graph = torch.compiler.is_compiling()
    kind = layer._packed.graph_kind if in_graph else _KIND.get()
    if kind is None or torch.is_grad_enabled() or x.device.type != "cpu" or x.ndim != 3 or not _packable(layer, in_graph):
        return None
    return kind


@functools.lru_cache(maxsize=2)
def native_on_cpu(kind: str) -> tuple[bool, str]:
    """(does this CPU run ``kind`` (bf16, or int8 GEMM) natively, why), asked once per process: the sampling loop
    asks before every chunk."""
    from ..precision import native_bf16, native_int8_gemm

    return native_bf16("cpu") if kind == "bf16" else native_int8_gemm()


def graph_kind_of(layer: nn.Conv1d | nn.ConvTranspose1d, kind: PackedKind | None) -> PackedKind | None:
    """The copy ``layer`` runs on inside a compiled graph whose caller asked for ``kind``: bf16, every layer;
    int8, the layers large enough to pack eagerly (the same layers as the eager int8 path), the smaller ones on bf16
    copies where the CPU runs bf16 natively, else plain."""
    if kind is None or not _packable(layer, in_graph=True):
        return None
    if kind == "bf16" or _packable(layer):
        return kind
    return "bf16" if native_on_cpu("bf16")[0] else None


def prepare_for_graph(module: nn.Module, kind: PackedKind | None) -> None:
    """Before calling a compiled function over ``module``'s layers: the packable ones will run on their ``kind``
    copy inside the graph (``None``: plain; see :func:`graph_kind_of`), each copy brought up to date now. int8
    needs a CPU with int8 GEMM instructions (fbgemm's packed weight, which other CPUs use, cannot be traced).
    The kind is stored on the layers, so every thread sampling this model shares it: sample one model under one
    precision at a time."""
    if kind not in (None, "bf16", "int8"):
        raise ValueError(f"weight copies inside a compiled graph are bf16, int8 or none, got {kind!r}")
    if kind == "int8" and not native_on_cpu("int8")[0]:
        raise ValueError(f"int8 weight copies cannot run inside a compiled graph here: {native_on_cpu('int8')[1]}")
    for layer in module.modules():
        if isinstance(layer, (PackableConv1d, PackableConvTranspose1d)):
            layer._packed.graph_kind = graph_kind_of(layer, kind)
            if layer._packed.graph_kind == "bf16":
                layer._bf16_copy()
            elif layer._packed.graph_kind == "int8":
                layer._int8_graph_copy()


class _Packed:
    """A layer's packed weight copies, one per kind, each rebuilt when the weight changes."""

    graph_kind: PackedKind | None = None  # what a compiled graph uses (see prepare_for_graph); a class default,
    # so an unpickled layer has it too

    def __init__(self) -> None:
        self.copies: dict[str, tuple[tuple[int, int], Any]] = {}

    def get(self, kind: str, weight: torch.Tensor, build: Callable[[torch.Tensor], Any]) -> Any:
        if torch.compiler.is_compiling():
            return self.copies[kind][1]  # brought up to date by prepare_for_graph, eagerly, before the call
        key = (weight.data_ptr(), weight._version)
        cached = self.copies.get(kind)
        if cached is None or cached[0] != key:
            fresh = build(weight.detach())
            old: Any = None if cached is None else cached[1]
            if _same_shapes(old, fresh):  # in place: a compiled graph holding these tensors sees the new values
                fresh = old.copy_(fresh) if isinstance(old, torch.Tensor) else tuple(o.copy_(f) for o, f in zip(old, fresh))
            cached = (key, fresh)
            self.copies[kind] = cached
        return cached[1]

    def __bool__(self) -> bool:
        return bool(self.copies)

    def __deepcopy__(self, memo: dict) -> _Packed:
        return _Packed()  # a copied layer (an EMA model) has weights of its own: it packs them itself

    def __getstate__(self) -> dict:
        return {"copies": {}}


def _same_shapes(old: Any, fresh: Any) -> bool:
    """Whether ``old`` (a tensor or a tuple of tensors) can take ``fresh``'s values in place."""
    if isinstance(old, torch.Tensor) and isinstance(fresh, torch.Tensor):
        return old.shape == fresh.shape and old.dtype == fresh.dtype
    return (
        isinstance(old, tuple) and isinstance(fresh, tuple) and len(old) == len(fresh)
        and all(_same_shapes(o, f) for o, f in zip(old, fresh))
    )


def _int8_matrix(matrix: torch.Tensor) -> Any:
    """torch's packed int8 weight (fbgemm on x86, qnnpack on ARM) for ``x @ matrix.T``: symmetric, one scale per
    output row. ``None`` if this torch cannot pack one (a build without a quantized engine, or a torch that has
    dropped the API, which 2.14 marks deprecated in favour of torchao); the layer then stays fp32, said once."""
    global _int8_unavailable
    matrix = matrix.float().contiguous()
    scale = (matrix.abs().amax(dim=1).clamp_min(1e-12) / 127.0).double()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # the deprecation notice of quantized tensors (see above)
            q = torch.quantize_per_channel(matrix, scale, torch.zeros(len(scale), dtype=torch.long), 0, torch.qint8)
            return torch.ops.quantized.linear_prepack(q, None)
    except (RuntimeError, AttributeError, NotImplementedError) as exc:
        if _int8_unavailable is None:
            _int8_unavailable = f"{type(exc).__name__}: {str(exc).strip().splitlines()[0][:160] if str(exc).strip() else ''}"
            log.warning("int8 head weights are unavailable in this torch (%s); those layers run fp32", _int8_unavailable)
        return None


def _int8_matmul(rows: torch.Tensor, packed: Any) -> torch.Tensor:
    """``rows @ matrix.T`` from the packed int8 weight: fbgemm's dynamic linear quantises ``rows`` per call (one
    scale per call) and accumulates in int32. ``reduce_range``: 7-bit activations, which fbgemm needs on CPUs
    without VNNI (AVX2) to keep its int16 pair sums from saturating."""
    return torch.ops.quantized.linear_dynamic(rows.contiguous(), packed, True)


def _int8_rows(matrix: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``matrix`` [out, in] as int8 rows and one fp32 scale per row (symmetric): the copy a graph takes."""
    matrix = matrix.float()
    scale = matrix.abs().amax(dim=1).clamp_min(1e-12) / 127.0
    rows = torch.round(matrix / scale[:, None]).clamp(-127, 127).to(torch.int8)
    return rows.contiguous(), scale.contiguous()


_ZERO_POINT = 128  # activations are uint8 around 128: symmetric, so the scale is the only statistic per call
_onednn_packs: dict[int, tuple[weakref.ref, int, torch.Tensor, torch.Tensor]] = {}


def _onednn_packed(weight: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """oneDNN's packed form of an int8 weight (and its zero points), built once per weight version."""
    key = id(weight)
    entry = _onednn_packs.get(key)
    if entry is None or entry[0]() is not weight or entry[1] != weight._version:
        packed = torch.ops.onednn.qlinear_prepack(weight, None)
        zeros = torch.zeros(weight.shape[0], dtype=torch.int32)
        entry = (weakref.ref(weight, lambda _: _onednn_packs.pop(key, None)), weight._version, packed, zeros)
        _onednn_packs[key] = entry
    return entry[2], entry[3]


@torch.library.custom_op("soundact::onednn_int8_mm", mutates_args=())
def onednn_int8_mm(rows: torch.Tensor, scale: torch.Tensor, weight: torch.Tensor, weight_scale: torch.Tensor) -> torch.Tensor:
    """``dequant(rows) @ dequant(weight).T`` in fp32 on oneDNN's int8 GEMM: ``rows`` [M, K] uint8 with zero point
    128 and the 0-dim ``scale``; ``weight`` [N, K] int8 with one scale per row. An opaque op to inductor, so the
    packed weight (which a graph cannot take) stays out of the graph."""
    packed, zeros = _onednn_packed(weight)
    zero_point = torch.tensor(_ZERO_POINT, dtype=torch.int32)
    return torch.ops.onednn.qlinear_pointwise.tensor(
        rows.contiguous(), scale, zero_point, packed, weight_scale, zeros, None, 1.0, 0, torch.float32, "none", [], ""
    )


@onednn_int8_mm.register_fake
def _(rows: torch.Tensor, scale: torch.Tensor, weight: torch.Tensor, weight_scale: torch.Tensor) -> torch.Tensor:
    return rows.new_empty((rows.shape[0], weight.shape[0]), dtype=torch.float32)


def _quantize_activations(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``x`` as uint8 around :data:`_ZERO_POINT` and its scale (traced into the graph, fused with what made ``x``)."""
    x = x.float()
    scale = (x.abs().amax() / 127.0).clamp_min(1e-12)
    return (torch.round(x / scale).clamp(-127, 127) + _ZERO_POINT).to(torch.uint8), scale


class PackableConv1d(nn.Conv1d):
    """``nn.Conv1d`` (same parameters, same state dict) with the packed fast paths described above."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._packed = _Packed()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        kind = _packed_kind(self, x)
        if kind is None:
            return super().forward(x)
        if kind == "bf16":
            return self._bf16_forward(x)
        return self._int8_graph_forward(x) if torch.compiler.is_compiling() else self._int8_forward(x)

    def _windows(self, x: torch.Tensor, zero: int = 0) -> torch.Tensor:
        """``[B, C, L_out, k]``: the k taps each output step reads, padded with ``zero`` as the layer pads."""
        (k,), (stride,) = self.kernel_size, self.stride
        pad = cast(tuple[int, ...], self.padding)[0]  # a tuple: "same"/"valid" strings never reach this path
        if pad:
            x = F.pad(x, (pad, pad), value=zero)
        return x.unsqueeze(-1) if k == 1 and stride == 1 else x.unfold(2, k, stride)

    def _bf16_copy(self) -> torch.Tensor:
        """The weight as a bf16 ``[out, in * k]`` matrix, rows (channel, tap)."""
        return self._packed.get("bf16", self.weight, lambda w: w.reshape(w.shape[0], -1).to(torch.bfloat16))

    def _bf16_forward(self, x: torch.Tensor) -> torch.Tensor:
        weight = self._bf16_copy()
        windows = self._windows(x.to(torch.bfloat16))
        batch, channels, length, k = windows.shape
        bias = self.bias
        if batch == 1:  # the control loop's case: no batch reordering at all
            cols = windows[0].transpose(1, 2).reshape(channels * k, length)  # rows (channel, tap), as the weight
            out = torch.mm(weight, cols).to(x.dtype)
            if bias is not None:
                out += bias.detach().to(out.dtype).unsqueeze(1)
            return out.unsqueeze(0)
        cols = windows.permute(1, 3, 0, 2).reshape(channels * k, batch * length)
        out = torch.mm(weight, cols).to(x.dtype).reshape(-1, batch, length).transpose(0, 1)
        if bias is not None:
            out = out + bias.detach().to(out.dtype)[None, :, None]
        return out.contiguous()

    def _int8_graph_copy(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The weight as int8 ``[out, in * k]`` rows (channel, tap) and their scales, for :func:`onednn_int8_mm`."""
        return self._packed.get("int8_graph", self.weight, lambda w: _int8_rows(w.reshape(w.shape[0], -1)))

    def _int8_graph_forward(self, x: torch.Tensor) -> torch.Tensor:
        weight, weight_scale = self._int8_graph_copy()
        q, scale = _quantize_activations(x)
        windows = self._windows(q, zero=_ZERO_POINT)
        batch, channels, length, k = windows.shape
        rows = windows.permute(0, 2, 1, 3).reshape(batch * length, channels * k)
        out = onednn_int8_mm(rows, scale, weight, weight_scale)  # [B * L, out]
        if self.bias is not None:
            out = out + self.bias.detach().float()
        return out.reshape(batch, length, -1).transpose(1, 2).to(x.dtype)

    def _int8_forward(self, x: torch.Tensor) -> torch.Tensor:
        packed = self._packed.get("int8", self.weight, lambda w: _int8_matrix(w.reshape(w.shape[0], -1)))
        if packed is None:
            return super().forward(x)
        windows = self._windows(x.float())
        batch, channels, length, k = windows.shape
        rows = windows.permute(0, 2, 1, 3).reshape(batch * length, channels * k)  # one row per output step
        out = _int8_matmul(rows, packed)  # [B * L, out]
        if self.bias is not None:
            out += self.bias.detach().float()
        return out.reshape(batch, length, -1).transpose(1, 2).contiguous().to(x.dtype)


class PackableConvTranspose1d(nn.ConvTranspose1d):
    """``nn.ConvTranspose1d`` with the same fast paths: one GEMM to every (output channel, tap) column, then
    ``fold`` adds the overlapping taps into place (the transposed convolution's col2im)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._packed = _Packed()

    def forward(self, x: torch.Tensor, output_size: list[int] | None = None) -> torch.Tensor:
        kind = _packed_kind(self, x) if output_size is None and self.output_padding == (0,) else None
        if kind is None:
            return super().forward(x, output_size)
        if kind == "bf16":
            weight = self._bf16_copy()
            batch, channels, length = x.shape
            xb = x.to(torch.bfloat16).transpose(0, 1).reshape(channels, batch * length)
            cols = torch.mm(weight, xb).to(x.dtype).reshape(-1, batch, length).transpose(0, 1)  # [B, out * k, L]
        elif torch.compiler.is_compiling():
            cols = self._int8_graph_cols(x)
            length = x.shape[2]
        else:
            packed = self._packed.get("int8", self.weight, lambda w: _int8_matrix(w.reshape(w.shape[0], -1).t()))
            if packed is None:
                return super().forward(x, output_size)
            batch, channels, length = x.shape
            rows = x.float().transpose(1, 2).reshape(batch * length, channels)
            cols = _int8_matmul(rows, packed).reshape(batch, length, -1).transpose(1, 2).to(x.dtype)
        return self._fold(cols, length)

    def _bf16_copy(self) -> torch.Tensor:
        """The weight ``[in, out, k]`` as a bf16 matrix with one row per (output channel, tap)."""
        return self._packed.get("bf16", self.weight, lambda w: w.reshape(w.shape[0], -1).t().to(torch.bfloat16))

    def _int8_graph_copy(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The weight ``[in, out, k]`` as int8 rows, one per (output channel, tap), and their scales."""
        return self._packed.get("int8_graph", self.weight, lambda w: _int8_rows(w.reshape(w.shape[0], -1).t()))

    def _int8_graph_cols(self, x: torch.Tensor) -> torch.Tensor:
        """``[B, out * k, L]``: every (output channel, tap) column, from the int8 copy (inside a graph)."""
        weight, weight_scale = self._int8_graph_copy()
        batch, channels, length = x.shape
        q, scale = _quantize_activations(x)
        rows = q.transpose(1, 2).reshape(batch * length, channels)
        cols = onednn_int8_mm(rows, scale, weight, weight_scale)
        return cols.reshape(batch, length, -1).transpose(1, 2).to(x.dtype)

    def _fold(self, cols: torch.Tensor, length: int) -> torch.Tensor:
        (k,), (stride,) = self.kernel_size, self.stride
        pad = cast(tuple[int, ...], self.padding)[0]
        out_len = (length - 1) * stride - 2 * pad + k
        out = F.fold(cols, output_size=(1, out_len), kernel_size=(1, k), stride=(1, stride), padding=(0, pad))
        out = out.squeeze(2)  # [B, out, L_out]
        if self.bias is not None:
            out = out + self.bias.detach().to(out.dtype)[None, :, None]
        return out


def weight_bytes(module: nn.Module, kind: PackedKind | None, exclude: str | None = None, in_graph: bool = False) -> int:
    """Bytes of parameters one forward pass of ``module`` reads: the weights of layers that take a packed path at
    its size (2 bytes bf16, 1 byte int8), everything else at its stored size (for the benchmark's floors);
    ``in_graph``: as a compiled step runs it (:func:`graph_kind_of`)."""
    size = {"bf16": 2, "int8": 1}
    taken: dict[int, int] = {}
    for m in module.modules():
        if kind and isinstance(m, (PackableConv1d, PackableConvTranspose1d)):
            layer_kind = graph_kind_of(m, kind) if in_graph else (kind if _packable(m) else None)
            if layer_kind is not None:
                taken[id(m.weight)] = size[layer_kind]
    return sum(
        p.numel() * taken.get(id(p), p.element_size())
        for name, p in module.named_parameters()
        if exclude is None or exclude not in name
    )
