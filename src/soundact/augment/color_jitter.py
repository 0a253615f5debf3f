"""Colour jitter for the camera frames: brightness, contrast, saturation and hue, drawn per sample.

Every observation step of a sample gets the same jitter (the same camera a tenth of a second apart
does not change its white balance); different samples get different ones. Applied in a fixed order,
brightness, contrast, saturation, hue, each clamped to [0, 1], with torchvision's definitions:

- brightness ``f``: ``x * f``;
- contrast ``f``: ``f * x + (1 - f) * mean(gray(x))`` (the frame's mean luma);
- saturation ``f``: ``f * x + (1 - f) * gray(x)``;
- hue ``h``: rotate the HSV hue by ``h`` turns;

with ``f ~ U(max(0, 1 - a), 1 + a)`` for a range ``a`` and ``h ~ U(-hue, hue)``. The defaults are those
of UMI / ManiWAV (0.3, 0.4, 0.5, 0.08). The identity in eval mode. Pure torch (no torchvision needed).
"""

from __future__ import annotations

import torch

from .base import Augmentation
from .params import ColorJitterParams

_LUMA = (0.299, 0.587, 0.114)  # ITU-R 601 luma (torchvision rounds the red weight to 0.2989)


def gray(x: torch.Tensor) -> torch.Tensor:
    """Luma of ``[..., 3, H, W]`` as ``[..., 1, H, W]``."""
    r, g, b = x.unbind(-3)
    return (_LUMA[0] * r + _LUMA[1] * g + _LUMA[2] * b).unsqueeze(-3)


def rgb_to_hsv(x: torch.Tensor) -> torch.Tensor:
    """``[..., 3, H, W]`` RGB in [0, 1] to HSV, every component in [0, 1] (hue in turns)."""
    r, g, b = x.unbind(-3)
    v, _ = x.max(dim=-3)
    mn, _ = x.min(dim=-3)
    delta = v - mn
    grey = delta == 0
    s = torch.where(v > 0, delta / torch.where(v > 0, v, torch.ones_like(v)), torch.zeros_like(v))
    d = torch.where(grey, torch.ones_like(delta), delta)  # no division by zero for greys (hue 0)
    h = torch.where(
        v == r,
        (g - b) / d,
        torch.where(v == g, 2.0 + (b - r) / d, 4.0 + (r - g) / d),
    )
    h = torch.where(grey, torch.zeros_like(h), torch.remainder(h / 6.0, 1.0))
    return torch.stack([h, s, v], dim=-3)


def hsv_to_rgb(x: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`rgb_to_hsv`."""
    h, s, v = x.unbind(-3)
    h6 = torch.remainder(h, 1.0) * 6.0
    # the standard piecewise form written as a clamp: each channel's distance from its hue sector
    def channel(n: float) -> torch.Tensor:
        k = torch.remainder(n + h6, 6.0)
        return v - v * s * torch.clamp(torch.minimum(k, 4.0 - k), 0.0, 1.0)

    return torch.stack([channel(5.0), channel(3.0), channel(1.0)], dim=-3)


class ColorJitter(Augmentation):
    """Frames ``[B, T, 3, H, W]`` in [0, 1]: per-sample brightness/contrast/saturation/hue jitter."""

    Params = ColorJitterParams
    modality = "vision"

    def factors(self, b: int, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """The per-sample draws ``[b]``: brightness, contrast, saturation factors and the hue shift."""
        p: ColorJitterParams = self.params  # type: ignore[assignment]
        dev = generator.device if generator is not None else None  # a generator draws on its own device
        u = lambda: torch.rand(b, generator=generator, dtype=torch.float64, device=dev)  # noqa: E731
        out = {}
        for name in ("brightness", "contrast", "saturation"):
            a = getattr(p, name)
            lo, hi = max(0.0, 1.0 - a), 1.0 + a
            out[name] = lo + (hi - lo) * u()
        out["hue"] = p.hue * (2.0 * u() - 1.0)
        return out

    def apply(self, x: torch.Tensor, f: dict[str, torch.Tensor]) -> torch.Tensor:  # type: ignore[override]  # shadows nn.Module.apply(fn) on purpose: the augmentations' common name
        """Jitter ``x`` [B, T, 3, H, W] with given per-sample draws (see :meth:`factors`)."""
        p: ColorJitterParams = self.params  # type: ignore[assignment]

        def per_sample(v: torch.Tensor) -> torch.Tensor:
            return v.to(device=x.device, dtype=x.dtype).view(-1, 1, 1, 1, 1)  # same for every frame

        if p.brightness > 0:
            x = (x * per_sample(f["brightness"])).clamp(0.0, 1.0)
        if p.contrast > 0:
            c = per_sample(f["contrast"])
            x = (c * x + (1 - c) * gray(x).mean(dim=(-2, -1), keepdim=True)).clamp(0.0, 1.0)
        if p.saturation > 0:
            s = per_sample(f["saturation"])
            x = (s * x + (1 - s) * gray(x)).clamp(0.0, 1.0)
        if p.hue > 0:
            hsv = rgb_to_hsv(x)
            h = torch.remainder(hsv[:, :, :1] + per_sample(f["hue"]), 1.0)
            x = hsv_to_rgb(torch.cat([h, hsv[:, :, 1:]], dim=2)).clamp(0.0, 1.0)
        return x

    def forward(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        if x.dim() != 5 or x.shape[2] != 3:
            raise ValueError(f"ColorJitter expects frames [B, T, 3, H, W], got {tuple(x.shape)}")
        if not x.is_floating_point():
            raise ValueError(f"ColorJitter expects floating-point frames in [0, 1], got {x.dtype}")
        if not self.training or x.numel() == 0:
            return x
        lo, hi = float(x.min()), float(x.max())
        if lo < -1e-3 or hi > 1 + 1e-3:
            raise ValueError(f"ColorJitter expects frames in [0, 1], got values in [{lo:.3g}, {hi:.3g}]")
        return self.apply(x, self.factors(x.shape[0], generator))

    def extra_repr(self) -> str:
        p: ColorJitterParams = self.params  # type: ignore[assignment]
        return f"brightness={p.brightness}, contrast={p.contrast}, saturation={p.saturation}, hue={p.hue}"
