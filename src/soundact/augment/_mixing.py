"""What the noise augmentations share: the level of the added clip, the channel scales and the mix.

The result of one draw, for a batch ``x`` of shape ``[B, C, S]``::

    out[b, c, :] = x[b, c, :] + scales[b, c] * noise[b, :]

where ``noise[b]`` is the clip *after* its level (gain or SNR) is applied, and is zero for the samples
that were not picked (probability ``1 - p``). :func:`mix` is that formula; :class:`MixDetails` holds
every term so tests (and curious users) can check what was added.

Level, per picked sample, drawn uniformly from ``level_range`` in the level's own unit:

- ``gain``: ``noise = g * clip`` with a linear factor ``g``;
- ``gain_db``: the same with ``g = 10 ** (gain_db / 20)``;
- ``snr_db``: ``noise = g * clip`` with ``g`` such that ``10 * log10(P_x / P_noise) == snr_db``, where
  ``P_x = mean over channels and samples of x**2`` (the clean window's mean power per channel) and
  ``P_noise = mean over samples of noise**2`` (the clip's power *before* the per-channel scales). With the
  background mode (scale 1 on every channel) that is each channel's SNR; a spatial mode gives channel
  ``c`` a fraction of the clip, so its own SNR is higher by ``-20 * log10(scales[c])`` dB.
  ``P_x`` is floored at ``snr_floor_db`` (dB re. a power of 1): a silent or near-silent window gets noise
  at ``snr_floor_db - snr_db`` rather than an infinite gain. A clip quieter than -100 dB is silence and
  adds nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..finite import all_finite
from .base import Augmentation
from .noise_sources import NoiseSource, _check_generator
from .params import NoiseMixParams

#: a noise clip quieter than this mean power (-100 dB) is treated as silence
SILENT_POWER = 1e-10


@dataclass
class MixDetails:
    """One draw of a noise augmentation. ``output == mix(x, noise, scales)``."""

    output: torch.Tensor  # [B, C, S]
    applied: torch.Tensor  # [B] bool: which samples got noise
    noise: torch.Tensor  # [B, S] the clip after its level; zero where not applied
    scales: torch.Tensor  # [B, C] per-channel factors on `noise`; zero where not applied
    level: torch.Tensor  # [B] the drawn gain / gain_db / snr_db value; NaN where not applied
    gain: torch.Tensor  # [B] the linear factor applied to the raw clip; zero where not applied


def mix(x: torch.Tensor, noise: torch.Tensor, scales: torch.Tensor) -> torch.Tensor:
    """``x[b, c] + scales[b, c] * noise[b]``: ``x`` [B, C, S], ``noise`` [B, S], ``scales`` [B, C]."""
    if x.dim() != 3 or noise.shape != (x.shape[0], x.shape[2]) or scales.shape != x.shape[:2]:
        raise ValueError(
            f"mix expects x [B, C, S], noise [B, S], scales [B, C]; got {tuple(x.shape)}, "
            f"{tuple(noise.shape)}, {tuple(scales.shape)}"
        )
    return x + scales.to(x.dtype).unsqueeze(-1) * noise.to(x.dtype).unsqueeze(1)


def uniform(n: int, lo: float, hi: float, generator: torch.Generator | None) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(n, generator=generator, dtype=torch.float64)


def mean_power(t: torch.Tensor, dims: tuple[int, ...]) -> torch.Tensor:
    """Mean of ``t**2`` over ``dims``, as float64 on the CPU (computed where ``t`` lives)."""
    acc = t.double() if t.device.type == "cpu" else t.float()  # not every accelerator has float64
    return acc.pow(2).mean(dim=dims).double().cpu()


def level_gains(
    level: str,
    values: torch.Tensor,
    clean_power: torch.Tensor,
    clip_power: torch.Tensor,
    snr_floor_db: float,
) -> torch.Tensor:
    """The linear factor on each raw clip, from the drawn ``values`` [n] and (for SNR) the powers [n]."""
    values = values.to(torch.float64)
    if level == "gain":
        return values
    if level == "gain_db":
        return 10.0 ** (values / 20.0)
    if level != "snr_db":
        raise ValueError(f"unknown level {level!r}; expected gain, gain_db or snr_db")
    p_clean = clean_power.to(torch.float64).clamp(min=10.0 ** (snr_floor_db / 10.0))
    target = p_clean / 10.0 ** (values / 10.0)
    silent = clip_power < SILENT_POWER
    return torch.where(silent, torch.zeros_like(target), (target / clip_power.clamp(min=SILENT_POWER)).sqrt())


class NoiseMixAugmentation(Augmentation):
    """Base of the noise augmentations: subclasses say how a clip is spread over the channels."""

    Params = NoiseMixParams
    modality = "audio"

    def __init__(
        self,
        params: NoiseMixParams,
        *,
        sample_rate: int,
        image_size: int,
        noise_source: NoiseSource | None = None,
    ):
        super().__init__(params, sample_rate=sample_rate, image_size=image_size)
        # a source can be handed in (tests, a user's own clips); otherwise it is built from the params
        self.noise_source = noise_source if noise_source is not None else params.noise.build(sample_rate)
        if self.noise_source.sample_rate != sample_rate:
            raise ValueError(
                f"{type(self).__name__}: the noise source gives {self.noise_source.sample_rate} Hz clips but the "
                f"audio is {sample_rate} Hz; build the source at the audio's rate"
            )

    # -- what subclasses define ----------------------------------------------------------------------
    def check_channels(self, channels: int) -> None:
        """Raise when the batch has a channel count this augmentation cannot use."""

    def draw_scales(self, n: int, channels: int, generator: torch.Generator | None) -> torch.Tensor:
        """Per-channel factors ``[n, channels]`` (float64) for ``n`` picked samples."""
        raise NotImplementedError

    # -- the draw ------------------------------------------------------------------------------------
    def _check_input(self, x: torch.Tensor) -> None:
        name = type(self).__name__
        if not isinstance(x, torch.Tensor) or x.dim() != 3:
            shape = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
            raise ValueError(f"{name} expects waveforms [B, C, S], got {shape}")
        if not x.is_floating_point():
            raise ValueError(f"{name} expects floating-point waveforms, got {x.dtype}")
        self.check_channels(x.shape[1])
        if not all_finite(x):
            raise ValueError(f"{name}: the input waveforms contain NaN or infinite values")

    def augment(self, x: torch.Tensor, generator: torch.Generator | None = None) -> MixDetails:
        """The training-time transform of ``x`` [B, C, S], with every term of the mix (whatever the mode)."""
        self._check_input(x)
        _check_generator(generator)
        b, c, s = x.shape
        prm: NoiseMixParams = self.params  # type: ignore[assignment]
        applied = torch.rand(b, generator=generator, dtype=torch.float64) < prm.p
        idx = applied.nonzero().flatten()
        k = idx.numel()
        dev = x.device
        # the mixed noise is made where x is, at x's dtype: only the picked rows are computed (in float64, on the
        # host, where the draws are) and moved, not a float64 [B, S] of zeros. The values are the same to the bit.
        noise_x = torch.zeros(b, s, dtype=x.dtype, device=dev)
        scales = torch.zeros(b, c, dtype=torch.float64)
        level = torch.full((b,), float("nan"), dtype=torch.float64)
        gain = torch.zeros(b, dtype=torch.float64)
        if k:
            clips = self.noise_source.sample_batch(k, s, generator).to(torch.float64)
            values = uniform(k, *prm.level_range, generator)
            picked = idx.to(dev)
            clean_power = mean_power(x.detach()[picked], (1, 2))
            g = level_gains(prm.level, values, clean_power, mean_power(clips, (1,)), prm.snr_floor_db)
            noise_x[picked] = (g.unsqueeze(1) * clips).to(device=dev, dtype=x.dtype)
            scales[idx] = self.draw_scales(k, c, generator)
            level[idx] = values
            gain[idx] = g
        out = mix(x, noise_x, scales.to(dev)) if k else x.clone()
        return MixDetails(out, applied.to(dev), noise_x, scales.to(dev), level.to(dev), gain.to(dev))

    def forward(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        if not self.training:
            return x
        return self.augment(x, generator).output

    def extra_repr(self) -> str:
        prm: NoiseMixParams = self.params  # type: ignore[assignment]
        return f"p={prm.p}, level={prm.level} {list(prm.level_range)}, source={self.noise_source!r}"
