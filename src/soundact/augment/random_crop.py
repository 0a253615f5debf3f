"""Random crop for the camera frames, resized back so that shapes never change.

Training: a crop of ``scale`` times each side (the paper: 0.95) at a random integer offset, resized
bilinearly back to the input's size. Evaluation: the *centre* crop, resized the same way. Eval mode is
deliberately not the identity: the policy was trained on crops (objects slightly magnified, borders
cut), so at evaluation it must see the same geometry, centred; this is what Diffusion Policy's crop
randomiser does (random crop in training, centre crop in eval). Skipping the crop at evaluation would
shift the image statistics the policy learned.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .base import Augmentation
from .params import RandomCropParams


def crop_and_resize(x: torch.Tensor, top: torch.Tensor, left: torch.Tensor, ch: int, cw: int) -> torch.Tensor:
    """Crop ``x`` [N, C, H, W] at per-image ``top``/``left`` [N] to ``ch x cw``, then resize back to ``H x W``.

    Bilinear, ``align_corners=False``. The crops are views stacked into one batch, so the resize is one
    ``interpolate`` call (measured here: faster than gathering per-image sampling grids).
    """
    h, w = x.shape[-2:]
    tops, lefts = top.tolist(), left.tolist()
    crops = torch.stack([img[:, t : t + ch, lf : lf + cw] for img, t, lf in zip(x, tops, lefts)])
    return F.interpolate(crops, size=(h, w), mode="bilinear", align_corners=False)


class RandomCrop(Augmentation):
    """Frames ``[B, T, 3, H, W]``: a random crop in training, the centre crop in eval, both resized to ``H x W``."""

    Params = RandomCropParams
    modality = "vision"

    def crop_size(self, h: int, w: int) -> tuple[int, int]:
        s = self.params.scale  # type: ignore[attr-defined]
        return max(1, min(h, round(s * h))), max(1, min(w, round(s * w)))

    def forward(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        if x.dim() != 5 or x.shape[2] != 3:
            raise ValueError(f"RandomCrop expects frames [B, T, 3, H, W], got {tuple(x.shape)}")
        if not x.is_floating_point():
            raise ValueError(f"RandomCrop expects floating-point frames in [0, 1], got {x.dtype}")
        b, t, c, h, w = x.shape
        ch, cw = self.crop_size(h, w)
        if ch == h and cw == w:
            return x
        if self.training:
            per = (b, 1) if self.params.same_for_frames else (b, t)  # type: ignore[attr-defined]
            gdev = generator.device if generator is not None else "cpu"
            top = torch.randint(h - ch + 1, per, generator=generator, device=gdev).expand(b, t)
            left = torch.randint(w - cw + 1, per, generator=generator, device=gdev).expand(b, t)
        else:
            top = torch.full((b, t), (h - ch) // 2)
            left = torch.full((b, t), (w - cw) // 2)
        out = crop_and_resize(x.reshape(b * t, c, h, w), top.reshape(-1), left.reshape(-1), ch, cw)
        return out.view(b, t, c, h, w)

    def extra_repr(self) -> str:
        return f"scale={self.params.scale}"  # type: ignore[attr-defined]
