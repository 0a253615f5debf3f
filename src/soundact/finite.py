"""The one-pass check that a tensor holds no NaN or Inf, for inputs checked on every training step."""

from __future__ import annotations

import torch


def all_finite(t: torch.Tensor) -> bool:
    """True when every element of ``t`` is finite. A NaN or an infinity makes the float64 sum non-finite
    (inf - inf is NaN), and float32 or bf16 values cannot overflow a float64 sum, so this is exactly
    ``torch.isfinite(t).all()`` in one pass instead of three, which matters because the policy and the noise
    augmentations check every training batch (measurements: docs/performance.md, "Where the CPU defaults come
    from"). Non-float tensors are finite by definition; float64 ones take the elementwise check (their sum could
    overflow)."""
    if not t.is_floating_point():
        return True
    if t.dtype == torch.float64:
        return bool(torch.isfinite(t).all())
    return bool(torch.isfinite(t.sum(dtype=torch.float64)))
