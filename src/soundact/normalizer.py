"""Per-dimension min-max normalisation of state and action to [-1, 1], saved inside the policy.

The ranges are buffers, so they travel in the policy's ``state_dict`` (and its safetensors checkpoint):
a trained model can never be run with ranges from some other dataset. Diffusion Policy's authors call
normalisation "a very common source of bugs"; hence the loud errors: an unfitted normaliser, an unknown key,
a wrong last dimension.

A dimension whose range is (nearly) constant (``max - min < eps``, e.g. a gripper that never moved) is not
stretched: it is shifted so that its constant value maps to 0, with scale 1 (as Diffusion Policy does).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import nn

from .errors import SoundactError


class NormalizerError(SoundactError, ValueError):
    pass


class Normalizer(nn.Module):
    """``Normalizer({"state": 4, "action": 3})``; :meth:`fit`; then :meth:`normalize` / :meth:`unnormalize`.

    Buffers per key: ``<key>_min`` and ``<key>_max`` (float32 [D]); ``fitted`` (bool). A fresh normaliser with
    the same dims loads a fitted one's state dict.
    """

    fitted: torch.Tensor  # a buffer (register_buffer): declared so type checkers know it is a tensor

    def __init__(self, dims: Mapping[str, int] | None = None, *, eps: float = 1e-4):
        super().__init__()
        dims = dict(dims) if dims is not None else {"state": 4, "action": 3}
        for key, d in dims.items():
            if not key.isidentifier():
                raise NormalizerError(f"normaliser key {key!r} must be an identifier (it names buffers)")
            if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 1:
                raise NormalizerError(f"normaliser dims[{key!r}] must be a positive int, got {d!r}")
            self.register_buffer(f"{key}_min", torch.zeros(int(d)))
            self.register_buffer(f"{key}_max", torch.zeros(int(d)))
        self.dims = {k: int(v) for k, v in dims.items()}
        self.eps = float(eps)
        self.register_buffer("fitted", torch.tensor(False))
        # the buffer's value kept on the host too: reading a GPU buffer waits for the device's queue, at every call
        self._fitted_host = False

    @classmethod
    def from_specs(cls, observation: Any, action: Any) -> Normalizer:
        """For a policy: ``state`` of ``observation.state_dim`` and ``action`` of ``action.dim`` dims."""
        return cls({"state": observation.state_dim, "action": action.dim})

    @property
    def is_fitted(self) -> bool:
        return getattr(self, "_fitted_host", False)

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs) -> None:
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)
        loaded = state_dict.get(prefix + "fitted")
        # the flag follows the flag loaded into the buffer (read from the given tensor, usually on the host, so a GPU
        # is not waited for); a state without it, or whose flag could not load or holds no value (meta), keeps it
        if isinstance(loaded, torch.Tensor) and loaded.shape == self.fitted.shape and not loaded.is_meta:
            self._fitted_host = bool(loaded.item())

    # -------------------------------------------------------------------------------------------
    def fit(self, data: Any) -> Normalizer:
        """Fit the ranges on ``data``: a mapping key -> array [..., D], an ``EpisodeStore`` (its data/state and
        data/action) or anything with ``lowdim_arrays()`` (an ``ObservationWindows`` dataset). Every key of
        the normaliser must be present."""
        arrays = self._arrays_of(data)
        missing = [k for k in self.dims if k not in arrays]
        if missing:
            raise NormalizerError(f"cannot fit: no data for {missing} (given: {sorted(arrays)})")
        new: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        for key, d in self.dims.items():
            x = arrays[key]
            x = x.detach().cpu().double().numpy() if isinstance(x, torch.Tensor) else np.asarray(x, dtype=np.float64)
            if x.ndim == 0 or x.shape[-1] != d:
                raise NormalizerError(f"cannot fit {key!r}: expected [..., {d}], got shape {list(x.shape)}")
            x = x.reshape(-1, d)
            if x.shape[0] == 0:
                raise NormalizerError(f"cannot fit {key!r}: no rows")
            if not np.all(np.isfinite(x)):
                raise NormalizerError(f"cannot fit {key!r}: the data has non-finite values")
            new[key] = (torch.from_numpy(x.min(0)).float(), torch.from_numpy(x.max(0)).float())
        for key, (lo, hi) in new.items():
            getattr(self, f"{key}_min").copy_(lo)
            getattr(self, f"{key}_max").copy_(hi)
        self.fitted.fill_(True)
        self._fitted_host = True
        return self

    @staticmethod
    def _arrays_of(data: Any) -> Mapping[str, Any]:
        if isinstance(data, Mapping):
            return data
        if hasattr(data, "lowdim_arrays"):
            return data.lowdim_arrays()
        from .data.store import EpisodeStore

        if isinstance(data, EpisodeStore):
            n = data.num_steps
            return {"state": data.read_steps("state", 0, n), "action": data.read_steps("action", 0, n)}
        raise NormalizerError(
            f"cannot fit on a {type(data).__name__}: give a mapping of arrays, an EpisodeStore or an ObservationWindows"
        )

    def _scale_offset(self, key: str, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if key not in self.dims:
            raise NormalizerError(f"unknown normaliser key {key!r} (known: {', '.join(self.dims)})")
        if not self.is_fitted:
            raise NormalizerError(
                "the normaliser is not fitted: call fit() on the training data, or load a trained policy's state dict"
            )
        d = self.dims[key]
        if x.ndim == 0 or x.shape[-1] != d:
            raise NormalizerError(f"{key}: expected a last dimension of {d}, got shape {list(x.shape)}")
        lo, hi = getattr(self, f"{key}_min"), getattr(self, f"{key}_max")
        rng = hi - lo
        flat = rng < self.eps
        # x' = scale * x + offset; [lo, hi] -> [-1, 1]; a flat dim: its value -> 0, scale 1
        scale = torch.where(flat, torch.ones_like(rng), 2.0 / torch.where(flat, torch.ones_like(rng), rng))
        offset = torch.where(flat, -lo, -1.0 - scale * lo)
        return scale.to(device=x.device, dtype=x.dtype), offset.to(device=x.device, dtype=x.dtype)

    def normalize(self, key: str, x: Any) -> torch.Tensor:
        x = self._tensor(x)
        scale, offset = self._scale_offset(key, x)
        return x * scale + offset

    def unnormalize(self, key: str, x: Any) -> torch.Tensor:
        x = self._tensor(x)
        scale, offset = self._scale_offset(key, x)
        return (x - offset) / scale

    def bounds(self, key: str, margin: float) -> tuple[np.ndarray, np.ndarray]:
        """The values of ``key`` that normalise into ``[-1 - 2 * margin, 1 + 2 * margin]``: the fitted range widened
        by ``margin`` of itself on each side (a flat dimension, whose scale is 1, by ``1 + 2 * margin`` units)."""
        edge = torch.full((2, self.dims[key]), 1.0 + 2.0 * margin, dtype=torch.float64)
        edge[0] *= -1
        lo_hi = self.unnormalize(key, edge.to(getattr(self, f"{key}_min").device)).cpu().numpy()
        return lo_hi[0], lo_hi[1]

    @staticmethod
    def _tensor(x: Any) -> torch.Tensor:
        if isinstance(x, torch.Tensor):
            return x if x.is_floating_point() else x.float()
        return torch.as_tensor(np.asarray(x), dtype=torch.float32)

    def extra_repr(self) -> str:
        return f"dims={self.dims}, fitted={self.is_fitted}"
