"""The 1-D conditional UNet of Diffusion Policy (Chi et al., 2023), written for this library.

It denoises an action trajectory ``[B, T, action_dim]`` (convolving over time, actions as channels), given a
diffusion step and a global conditioning vector. Every residual block is conditioned by FiLM: the step embedding
joined with the conditioning vector gives a per-channel scale and bias.

Layout for ``down_dims = [d0, d1, d2]``::

    x --[res(a->d0), res(d0), down]--[res(d0->d1), res(d1), down]--[res(d1->d2), res(d2)]   (down path)
      --[res(d2), res(d2)]                                                                  (mid)
      --[cat skip, res(2*d2->d1), res(d1), up]--[cat skip, res(2*d1->d0), res(d0), up]      (up path)
      --[conv block(d0), 1x1 conv -> a]

The last level does not downsample, so the time axis is halved ``len(down_dims) - 1`` times. Horizons that are not
a multiple of ``2 ** (len(down_dims) - 1)`` are zero-padded at the end on the way in and cropped on the way out,
so any horizon works (the paper's 16 with three levels needs no padding).
"""

from __future__ import annotations

import math
from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from ..accel.packed_conv import PackableConv1d, PackableConvTranspose1d


class SinusoidalStepEmbedding(nn.Module):
    """Transformer-style sin/cos embedding of the (integer) diffusion step."""

    def __init__(self, dim: int):
        super().__init__()
        if dim < 2 or dim % 2:
            raise ValueError(f"step embedding width must be an even number >= 2, got {dim}")
        self.dim = dim

    def forward(self, steps: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        # computed in float32 whatever the autocast state: step values up to ~1000 need the precision
        freqs = torch.exp(
            torch.arange(half, device=steps.device, dtype=torch.float32) * (-math.log(10000.0) / max(half - 1, 1))
        )
        angles = steps.to(torch.float32)[:, None] * freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish, length-preserving."""

    def __init__(self, in_ch: int, out_ch: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.conv = PackableConv1d(in_ch, out_ch, kernel_size, padding=kernel_size // 2)
        self.norm = nn.GroupNorm(n_groups, out_ch)
        self.act = nn.Mish()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.norm(self.conv(x)))


class FiLMResidualBlock(nn.Module):
    """Two conv blocks; the first one's output is modulated per channel by ``scale * h + bias`` from ``cond``."""

    def __init__(self, in_ch: int, out_ch: int, cond_dim: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.block1 = Conv1dBlock(in_ch, out_ch, kernel_size, n_groups)
        self.block2 = Conv1dBlock(out_ch, out_ch, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_ch))
        # a 1x1 conv only where the width changes, so the skip is an identity otherwise
        self.skip = PackableConv1d(in_ch, out_ch, 1) if in_ch != out_ch else nn.Identity()
        self.out_ch = out_ch

    def forward(self, x: torch.Tensor, cond: torch.Tensor | None, film_out: torch.Tensor | None = None) -> torch.Tensor:
        """``film_out`` [B, 2*out_ch], when given, is this block's FiLM projection computed ahead (see
        :meth:`ConditionalUnet1D.plan`); ``cond`` is then unused."""
        h = self.block1(x)
        if film_out is None:
            film_out = self.film(cond)
        scale, bias = film_out.unsqueeze(-1).chunk(2, dim=1)  # each [B, out_ch, 1]
        h = scale * h + bias
        h = self.block2(h)
        return h + self.skip(x)


class ConditionalUnet1D(nn.Module):
    """``forward(x [B, T, input_dim], steps [B] or scalar, cond [B, cond_dim]) -> [B, T, input_dim]``."""

    def __init__(
        self,
        input_dim: int,
        cond_dim: int,
        down_dims: list[int] | tuple[int, ...] = (256, 512, 1024),
        kernel_size: int = 5,
        n_groups: int = 8,
        step_embed_dim: int = 128,
    ):
        """One function on purpose: the network built layer by layer, in the order data flows."""
        super().__init__()
        down_dims = [int(d) for d in down_dims]
        if input_dim < 1:
            raise ValueError(f"input_dim must be >= 1, got {input_dim}")
        if cond_dim < 0:
            raise ValueError(f"cond_dim must be >= 0, got {cond_dim}")
        if not down_dims or any(d < 1 for d in down_dims):
            raise ValueError(f"down_dims must be a non-empty list of positive ints, got {down_dims}")
        if kernel_size < 1 or kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be a positive odd int (length-preserving padding), got {kernel_size}")
        bad = [d for d in down_dims if d % n_groups]
        if n_groups < 1 or bad:
            raise ValueError(f"n_groups ({n_groups}) must divide every entry of down_dims; it does not divide {bad}")

        self.input_dim = input_dim
        self.cond_dim = cond_dim
        self.n_down = len(down_dims) - 1
        film_dim = step_embed_dim + cond_dim

        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, 4 * step_embed_dim),
            nn.Mish(),
            nn.Linear(4 * step_embed_dim, step_embed_dim),
        )

        def res(i: int, o: int) -> FiLMResidualBlock:
            return FiLMResidualBlock(i, o, film_dim, kernel_size, n_groups)

        widths = [input_dim, *down_dims]
        self.down = nn.ModuleList()
        for level, (w_in, w_out) in enumerate(zip(widths[:-1], widths[1:])):
            last = level == len(down_dims) - 1
            self.down.append(
                nn.ModuleList(
                    [
                        res(w_in, w_out),
                        res(w_out, w_out),
                        PackableConv1d(w_out, w_out, 3, stride=2, padding=1) if not last else nn.Identity(),
                    ]
                )
            )

        mid = down_dims[-1]
        self.mid = nn.ModuleList([res(mid, mid), res(mid, mid)])

        # the up path mirrors the down path's levels except the input one; each level takes the skip of its twin
        # (as in Diffusion Policy, the first level's skip is not used: the final conv block works at that level)
        self.up = nn.ModuleList()
        for w_out, w_in in reversed(list(zip(down_dims[:-1], down_dims[1:]))):
            self.up.append(
                nn.ModuleList(
                    [
                        res(2 * w_in, w_out),
                        res(w_out, w_out),
                        PackableConvTranspose1d(w_out, w_out, 4, stride=2, padding=1),
                    ]
                )
            )

        self.final = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
            PackableConv1d(down_dims[0], input_dim, 1),
        )

    def film_blocks(self) -> list[FiLMResidualBlock]:
        """Every FiLM block in the order :meth:`forward` calls them."""
        out: list[FiLMResidualBlock] = []
        for res1, res2, _ in map(_level, self.down):
            out += [res1, res2]
        out += [cast(FiLMResidualBlock, block) for block in self.mid]
        for res1, res2, _ in map(_level, self.up):
            out += [res1, res2]
        return out

    @torch.no_grad()
    def plan(self, steps: torch.Tensor, cond: torch.Tensor | None) -> list[list[torch.Tensor]]:
        """Every FiLM projection a whole sampling run needs, computed once: ``plan[i][k]`` is block ``k``'s
        ``[B, 2*out_ch]`` scale and bias at denoising step ``steps[i]``.

        The FiLM input is ``mish(cat(step_embedding(t), cond))`` and Mish is elementwise, so each block's linear
        splits into a step part (one row per timestep) and a conditioning part (one per chunk): the per-step work
        of the projections, ~17 % of the paper-size UNet's weights, disappears from the denoising loop.
        """
        batch = 1 if cond is None else cond.shape[0]
        embed, layers = self.step_encoder[0], self.step_encoder[1:]
        emb = embed(steps.reshape(-1))  # float32 always
        if not torch.is_autocast_enabled(emb.device.type):
            emb = emb.to(layers[0].weight.dtype)  # outside autocast, the dtype the module was cast to
        step_act = F.mish(layers(emb))  # [S, step_dim]
        if self.cond_dim and cond is None:
            raise ValueError(f"expected cond of shape [B, {self.cond_dim}], got None")
        cond_act = F.mish(cond.to(step_act.dtype)) if cond is not None and self.cond_dim else None
        n_step = step_act.shape[1]
        per_block = []
        for block in self.film_blocks():
            linear = cast(nn.Linear, block.film[1])
            w = linear.weight
            by_step = F.linear(step_act, w[:, :n_step].to(step_act.dtype))  # [S, 2*out]
            by_cond = linear.bias if cond_act is None else F.linear(cond_act, w[:, n_step:].to(cond_act.dtype), linear.bias)
            per_block.append(by_step[:, None, :] + by_cond.expand(batch, -1)[None])  # [S, B, 2*out]
        return [[p[i] for p in per_block] for i in range(step_act.shape[0])]

    @property
    def length_multiple(self) -> int:
        """Internal time length must be a multiple of this; inputs are padded up to it."""
        return 2**self.n_down

    def forward(
        self,
        x: torch.Tensor,
        steps: torch.Tensor | int | None,
        cond: torch.Tensor | None = None,
        film_plan: list[torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """``film_plan`` (one entry of :meth:`plan`) replaces ``steps`` and ``cond`` in the sampling loop."""
        if x.ndim != 3 or x.shape[-1] != self.input_dim:
            raise ValueError(f"expected x of shape [B, T, {self.input_dim}], got {tuple(x.shape)}")
        batch, horizon = x.shape[0], x.shape[1]
        film = None
        if film_plan is None:
            steps = torch.as_tensor(steps, device=x.device)
            if steps.ndim == 0:
                steps = steps.expand(batch)
            film = self.step_encoder(steps)
            if self.cond_dim:
                if cond is None or cond.shape != (batch, self.cond_dim):
                    got = None if cond is None else tuple(cond.shape)
                    raise ValueError(f"expected cond of shape [{batch}, {self.cond_dim}], got {got}")
                film = torch.cat([film, cond.to(film.dtype)], dim=-1)
        planned = iter(film_plan) if film_plan is not None else None

        def res(block: FiLMResidualBlock, h: torch.Tensor) -> torch.Tensor:
            return block(h, film, next(planned) if planned is not None else None)

        h = x.transpose(1, 2)  # [B, C, T]: convolve over time
        pad = (-horizon) % self.length_multiple
        if pad:
            h = F.pad(h, (0, pad))

        skips = []
        for res1, res2, down in map(_level, self.down):
            h = res(res2, res(res1, h))
            skips.append(h)
            h = down(h)
        for block in self.mid:
            h = res(cast(FiLMResidualBlock, block), h)
        for res1, res2, up in map(_level, self.up):
            h = torch.cat([h, skips.pop()], dim=1)
            h = up(res(res2, res(res1, h)))
        h = self.final(h)
        return h[..., :horizon].transpose(1, 2)


def _level(m: nn.Module) -> tuple[FiLMResidualBlock, FiLMResidualBlock, nn.Module]:
    """One level of the down or up path (a ModuleList): its two FiLM blocks and its resampling layer, typed."""
    res1, res2, resample = cast(nn.ModuleList, m)
    return cast(FiLMResidualBlock, res1), cast(FiLMResidualBlock, res2), resample
