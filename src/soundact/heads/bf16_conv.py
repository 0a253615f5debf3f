"""A Conv1d that can run batch-1 CPU inference as one bf16 matrix product over a bf16 copy of its weights.

Why: at batch 1 the UNet's convolutions see 4 to 16 time steps, so each is a matrix-vector-like product bound by
reading its weights. oneDNN's bf16 convolution is *slower* than its fp32 one at these lengths (measured on a
2-core AMX Xeon: a 1024-channel kernel-5 conv over 4 steps, 0.90 ms in fp32 against 1.22 ms in bf16), but the
same product written as im2col plus one bf16 GEMM reads half the bytes and takes 0.28 to 0.34 ms. So a layer
keeps an im2col-shaped bf16 copy of its weight (``[out, in * k]``) and uses it where the caller turns it on with
:func:`bf16_weights`; everywhere else (training, fp32 inference, autograd) it is a plain ``nn.Conv1d``.

The copy is rebuilt whenever the weight changes: it is keyed on the weight's storage and its in-place version
counter, which optimizer steps, EMA updates and ``load_state_dict`` all bump. Layers too small to gain (under
:data:`MIN_PACKED_NUMEL` weights) stay in fp32: there the casts cost more than the bytes saved. The product
accumulates in fp32 (AMX and AVX512-BF16 do); inputs and weights are rounded to bf16, so outputs differ from the
fp32 layer by about 2**-8 relative, which the head's tests bound.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from contextvars import ContextVar
from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

# measured on a 2-core AMX Xeon, one layer at batch 1: a 512->256 kernel-5 conv (655 k weights) runs 1.9x faster,
# a 256-channel one (328 k) only 1.1x, a 128-channel one (82 k) 2x slower. The line sits above the 256-channel
# layers, so the CPU profile's head (at most 328 k per layer; no faster either way) keeps its exact fp32 numbers.
MIN_PACKED_NUMEL = 1 << 19

_ENABLED: ContextVar[bool] = ContextVar("soundact_bf16_conv_weights", default=False)


@contextlib.contextmanager
def bf16_weights(enabled: bool = True) -> Iterator[None]:
    """Within this block, in this thread only, :class:`PackableConv1d` layers run on their bf16 weight copy
    (inference only: with autograd on they stay plain convolutions)."""
    token = _ENABLED.set(enabled)
    try:
        yield
    finally:
        _ENABLED.reset(token)


def _use_bf16(layer: nn.Module, x: torch.Tensor, weight: torch.Tensor) -> bool:
    return (
        _ENABLED.get()
        and not torch.is_grad_enabled()
        and x.device.type == "cpu"
        and x.ndim == 3
        and weight.numel() >= MIN_PACKED_NUMEL
        and getattr(layer, "groups", 1) == 1
        and getattr(layer, "padding_mode", "zeros") == "zeros"
        and isinstance(getattr(layer, "padding", None), tuple)
    )


class _PackedWeight:
    """A bf16 copy of a layer's weight in the layout its GEMM wants, rebuilt when the weight changes."""

    def __init__(self) -> None:
        self.key: tuple[int, int] | None = None
        self.value: torch.Tensor | None = None

    def get(self, weight: torch.Tensor, layout) -> torch.Tensor:
        key = (weight.data_ptr(), weight._version)
        if self.key != key or self.value is None:
            self.value = layout(weight.detach()).to(torch.bfloat16).contiguous()
            self.key = key
        return self.value

    def __deepcopy__(self, memo: dict) -> _PackedWeight:
        return _PackedWeight()  # a copied layer (an EMA model) has weights of its own: it packs them itself

    def __getstate__(self) -> dict:
        return {"key": None, "value": None}


class PackableConv1d(nn.Conv1d):
    """``nn.Conv1d`` (same parameters, same state dict) with the bf16 im2col fast path described above."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._packed = _PackedWeight()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if _use_bf16(self, x, self.weight):
            return self._bf16_forward(x)
        return super().forward(x)

    def packed_weight(self) -> torch.Tensor:
        """The ``[out, in * kernel]`` bf16 copy of the weight (rows ordered channel, then tap)."""
        return self._packed.get(self.weight, lambda w: w.reshape(w.shape[0], -1))

    def _bf16_forward(self, x: torch.Tensor) -> torch.Tensor:
        (k,), (stride,), (dilation,) = self.kernel_size, self.stride, self.dilation
        pad = cast(tuple[int, ...], self.padding)[0]  # a tuple: "same"/"valid" strings never reach this path
        weight, bias = self.packed_weight(), self.bias
        xb = x.to(torch.bfloat16)
        if pad:
            xb = F.pad(xb, (pad, pad))
        if k == 1 and stride == 1:
            windows = xb.unsqueeze(-1)
        else:
            windows = xb.unfold(2, dilation * (k - 1) + 1, stride)  # [B, C, L_out, span]
            if dilation > 1:
                windows = windows[..., ::dilation]
        batch, channels, length, _ = windows.shape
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


class PackableConvTranspose1d(nn.ConvTranspose1d):
    """``nn.ConvTranspose1d`` with the same bf16 fast path: one GEMM to every (output channel, tap) column, then
    ``fold`` adds the overlapping taps into place (the transposed convolution's col2im)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._packed = _PackedWeight()

    def forward(self, x: torch.Tensor, output_size: list[int] | None = None) -> torch.Tensor:
        if output_size is None and self.output_padding == (0,) and self.dilation == (1,) and _use_bf16(self, x, self.weight):
            return self._bf16_forward(x)
        return super().forward(x, output_size)

    def packed_weight(self) -> torch.Tensor:
        """The ``[out * kernel, in]`` bf16 copy of the weight (rows ordered output channel, then tap)."""
        return self._packed.get(self.weight, lambda w: w.reshape(w.shape[0], -1).t())

    def _bf16_forward(self, x: torch.Tensor) -> torch.Tensor:
        (k,), (stride,) = self.kernel_size, self.stride
        pad = cast(tuple[int, ...], self.padding)[0]
        batch, channels, length = x.shape
        out_len = (length - 1) * stride - 2 * pad + k
        xb = x.to(torch.bfloat16).transpose(0, 1).reshape(channels, batch * length)
        cols = torch.mm(self.packed_weight(), xb).to(x.dtype)  # [out * k, B * L]
        cols = cols.reshape(-1, batch, length).transpose(0, 1)  # [B, out * k, L]
        out = F.fold(cols, output_size=(1, out_len), kernel_size=(1, k), stride=(1, stride), padding=(0, pad))
        out = out.squeeze(2)  # [B, out, L_out]
        if self.bias is not None:
            out = out + self.bias.detach().to(out.dtype)[None, :, None]
        return out


def weight_bytes(module: nn.Module, bf16_weights: bool, exclude: str | None = None) -> int:
    """Bytes of parameters one forward pass of ``module`` reads: the weights of layers that take the bf16 path at
    2 bytes each when ``bf16_weights``, everything else at its stored size (for the benchmark's floors)."""
    packed = {
        id(m.weight)
        for m in module.modules()
        if bf16_weights and isinstance(m, (PackableConv1d, PackableConvTranspose1d)) and m.weight.numel() >= MIN_PACKED_NUMEL
    }
    return sum(
        p.numel() * (2 if id(p) in packed else p.element_size())
        for name, p in module.named_parameters()
        if exclude is None or exclude not in name
    )
