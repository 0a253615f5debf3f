"""What every head built on the FiLM UNet (:mod:`.unet1d`) shares: the network, its CPU weight copies, the opt-in
compiled step and the input checks. The heads differ in what the UNet is trained to predict and how a trajectory is
sampled from it: :mod:`.diffusion_unet` (denoising, diffusers' schedulers) and :mod:`.flow_unet` (flow matching,
an ODE solved in a few steps).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import time
from typing import Any, Literal

import torch

from ..accel import packed_conv as packing
from ..accel.packed_conv import PackedKind, prepare_for_graph
from ..precision import native_bf16
from .base import ActionHead
from .params import UnetParams
from .unet1d import ConditionalUnet1D

log = logging.getLogger(__name__)


@functools.lru_cache(maxsize=1)
def _cpu_has_native_bf16() -> bool:
    return native_bf16("cpu")[0]


def _planned_step(unet: ConditionalUnet1D, x: torch.Tensor, film_plan: list[torch.Tensor]) -> torch.Tensor:
    """One denoising step with its FiLM projections planned ahead: what ``compile_denoiser`` hands to torch.compile
    (a module-level function taking the UNet, so a copied head never calls into the original's weights)."""
    return unet(x, None, film_plan=film_plan).float()


def randn(shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device) -> torch.Tensor:
    # drawn on the generator's own device, so a CPU generator gives the same numbers whatever the model's device
    gen_device = generator.device if generator is not None else device
    return torch.randn(shape, generator=generator, device=gen_device, dtype=torch.float32).to(device)


def blend_prefix(x: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None) -> torch.Tensor:
    """``x`` with its first ``d`` steps replaced by ``target`` [B, d, A] (hard inpainting), or, with per-step
    weights ``w`` [d], moved to ``w * target + (1 - w) * x`` (soft inpainting: a weight of 1 keeps the step, 0
    leaves the sample free). Applied after every solver step, with ``target`` the prefix at that step's noise
    level, a soft weight pulls the sample towards the prefix without pinning it there."""
    d = target.shape[1]
    if d == 0:
        return x
    x = x.clone()
    if weight is None:
        x[:, :d] = target
    else:
        w = weight[None, :, None]
        x[:, :d] = w * target + (1 - w) * x[:, :d]
    return x


def per_step_weight(weight: torch.Tensor | None, blends: int) -> torch.Tensor | None:
    """The weight to blend with at each of ``blends`` solver steps so that, compounded, a step is pulled towards
    the prefix by ``weight`` overall: ``1 - (1 - w) ** (1 / blends)``. (Blending by ``w`` at every step would pull
    by ``1 - (1 - w) ** blends``: 0.94 for ``w = 0.5`` over four steps, so a soft mask would act as a hard one.)
    Weights of exactly 1 and 0 stay as they are."""
    if weight is None:
        return None
    return torch.where(weight >= 1, torch.ones_like(weight), 1 - (1 - weight).clamp(min=0) ** (1.0 / blends))


class UnetHead(ActionHead):
    """A head whose network is the FiLM UNet; subclasses give ``Params``, ``compute_loss`` and ``sample``."""

    Params: type[UnetParams] = UnetParams
    params: UnetParams

    def __init__(self, params: UnetParams | dict, *, action_dim: int, horizon: int, cond_dim: int):
        if not isinstance(params, self.Params):
            params = self.Params.model_validate(params)
        for name, value, low in (("action_dim", action_dim, 1), ("horizon", horizon, 1), ("cond_dim", cond_dim, 0)):
            if not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
        super().__init__(params, action_dim=action_dim, horizon=horizon, cond_dim=cond_dim)
        self.unet = ConditionalUnet1D(
            input_dim=action_dim,
            cond_dim=cond_dim,
            down_dims=params.down_dims,
            kernel_size=params.kernel_size,
            n_groups=params.n_groups,
            step_embed_dim=params.step_embed_dim,
        )
        self._compiled_step: Any = None  # set by compile_denoiser (opt-in)
        # which weight copies the loop's large convolutions use on a CPU (see packed_kind): "auto" (bf16 under
        # bf16 autocast on a native-bf16 CPU), "int8" (opt-in) or "fp32" (the reference the others are tested against)
        self.cpu_weights: Literal["auto", "fp32", "int8"] = "auto"

    # -- inference precision ---------------------------------------------------------------------------
    @staticmethod
    def _fp32_on_cpu(device: torch.device) -> bool:
        """Whether the denoising loop leaves a caller's CPU autocast for fp32.

        At batch 1 the loop is ~50 small convolutions over 16-step sequences per denoising step: bound by reading
        weights and by per-call overhead, not by arithmetic. On a CPU, autocast loses there even with AMX: every step
        re-casts the fp32 weights, and oneDNN's bf16 convolutions are slow at these lengths, while the encoders,
        which are compute bound, gain from bf16 (measurements: docs/performance.md, "Where the CPU defaults come
        from"). So on a CPU the encoders follow the caller's precision and this loop runs in fp32, except for the
        large convolutions, which use bf16 weight copies where the CPU has native bf16 (see :meth:`packed_kind`).
        """
        return device.type == "cpu" and torch.is_autocast_enabled("cpu")

    def packed_kind(self, device: torch.device) -> PackedKind | None:
        """Which packed weight copies the loop's large convolutions run on here (:mod:`soundact.accel.packed_conv`), if any.

        ``cpu_weights = "auto"`` (the default): bf16 copies where the caller asked for bf16 (CPU autocast in bf16)
        and the CPU runs bf16 natively (an emulating CPU would be ~100x slower); ``"int8"``: int8 copies on any
        CPU (opt-in: coarser rounding); ``"fp32"``: none. Off the CPU, never. A compiled step takes the bf16
        copies too (as inputs of its graph), and int8 ones where the CPU has int8 GEMM instructions (oneDNN's
        int8 GEMM; fbgemm's packed weights, which other CPUs use, cannot be traced: there a compiled step runs
        fp32). Everything else in the loop (GroupNorm, Mish, FiLM, the small layers, the scheduler) stays fp32,
        except that inside a graph the small layers take bf16 copies where the CPU runs bf16 natively.
        """
        if device.type != "cpu" or self.cpu_weights == "fp32":
            return None
        if self.cpu_weights == "int8":
            return "int8" if self._compiled_step is None or packing.native_on_cpu("int8")[0] else None
        bf16 = self._fp32_on_cpu(device) and torch.get_autocast_dtype("cpu") == torch.bfloat16
        return "bf16" if bf16 and _cpu_has_native_bf16() else None

    # -- optional compiled step ------------------------------------------------------------------------
    def compile_denoiser(self, warmup_batch: int | None = 1, **compile_options: Any) -> float:
        """Opt in to running each denoising step through ``torch.compile`` (inductor); returns the seconds the
        warm-up (the compilation) took, 0 without one.

        At batch 1 a step is ~50 small kernels whose per-call overhead outweighs their arithmetic; inductor fuses
        GroupNorm, Mish and FiLM into the convolutions' neighbours. The compilation costs tens of seconds per
        process (less with inductor's on-disk cache warm), so it suits a robot that loads once and runs for
        hours, not a test. The warm-up samples one chunk at ``warmup_batch`` so the control loop never waits
        for it; the graph is specialised to that batch size (another size compiles once more). If compiling
        fails (no C++ compiler, an unsupported op), one WARNING says why and the step runs eagerly from then on.
        The scheduler's update stays outside the graph: it indexes by timestep and would recompile per step.
        """
        options = {"dynamic": False, **compile_options}
        self._compiled_step = torch.compile(_planned_step, **options)
        if not warmup_batch:
            return 0.0
        param = next(self.unet.parameters())
        start = time.perf_counter()
        self.sample(torch.zeros(warmup_batch, self.cond_dim, device=param.device),
                    generator=torch.Generator().manual_seed(0))
        return time.perf_counter() - start

    @property
    def is_compiled(self) -> bool:
        """Whether sampling runs the compiled step (False before ``compile_denoiser`` or after a fallback)."""
        return self._compiled_step is not None

    def _denoise(self, x: torch.Tensor, film_plan: list[torch.Tensor]) -> torch.Tensor:
        if self._compiled_step is not None:
            try:
                return self._compiled_step(self.unet, x, film_plan)
            except Exception as exc:  # noqa: BLE001 - the compiler's fault only if the eager step works
                out = _planned_step(self.unet, x, film_plan)  # an error of the inputs raises here, as without compile
                reason = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
                log.warning("torch.compile of the denoising step failed (%s%s); sampling runs eagerly",
                            type(exc).__name__, f": {reason}" if reason else "")
                self._compiled_step = None
                return out
        return _planned_step(self.unet, x, film_plan)

    @torch.no_grad()
    def sample(self, cond: torch.Tensor, generator: torch.Generator | None = None,  # pragma: no cover
               num_inference_steps: int | None = None, reference: bool = False,
               prefix: torch.Tensor | None = None, noise: torch.Tensor | None = None,
               prefix_weight: torch.Tensor | None = None) -> torch.Tensor:
        """Normalised trajectories ``[B, horizon, action_dim]``; ``prefix`` [B, d, action_dim] keeps given leading
        actions exactly and samples the rest around them (real-time chunking); ``prefix_weight`` [d] in [0, 1]
        softens that per step (1: kept exactly, the default; 0: ignored; between: pulled towards it at every
        solver step, see :func:`blend_prefix`); ``noise`` replaces the starting draw."""
        raise NotImplementedError

    # -- checks ----------------------------------------------------------------------------------------
    def _check_cond(self, cond: torch.Tensor) -> None:
        if cond.ndim != 2 or cond.shape[1] != self.cond_dim:
            raise ValueError(f"cond must have shape [B, {self.cond_dim}], got {tuple(cond.shape)}")

    def _check_actions(self, cond: torch.Tensor, actions: torch.Tensor) -> None:
        self._check_cond(cond)
        expected = (cond.shape[0], self.horizon, self.action_dim)
        if tuple(actions.shape) != expected:
            raise ValueError(f"actions must have shape {list(expected)}, got {list(actions.shape)}")

    def check_prefix(self, prefix: torch.Tensor | None, batch: int, device: torch.device,
                     weight: torch.Tensor | None = None) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """(a committed prefix for real-time chunking, ``[batch, d, action_dim]`` with ``0 <= d < horizon``; its
        per-step weights ``[d]`` in [0, 1], None where every step is kept exactly)."""
        if prefix is None:
            if weight is not None:
                raise ValueError("prefix_weight was given without a prefix")
            return None, None
        if prefix.ndim != 3 or prefix.shape[0] != batch or prefix.shape[2] != self.action_dim \
                or not 0 <= prefix.shape[1] < self.horizon:
            raise ValueError(f"prefix must have shape [{batch}, d, {self.action_dim}] with 0 <= d < horizon "
                             f"({self.horizon}), got {list(prefix.shape)}")
        if not torch.isfinite(prefix).all():
            raise ValueError("prefix (the committed actions) contains NaN or Inf values")
        if weight is not None:
            if weight.ndim != 1 or weight.shape[0] != prefix.shape[1]:
                raise ValueError(f"prefix_weight must have shape [d = {prefix.shape[1]}] (one weight per prefix "
                                 f"step), got {list(weight.shape)}")
            if not torch.isfinite(weight).all() or bool(((weight < 0) | (weight > 1)).any()):
                raise ValueError(f"prefix_weight must lie in [0, 1], got {weight.tolist()}")
            weight = None if bool((weight == 1).all()) else weight.to(device=device, dtype=torch.float32)
        return prefix.to(device=device, dtype=torch.float32), weight

    def _loop_context(self, device: torch.device):
        """(autocast context of the sampling loop, packed weight kind): fp32 on a CPU (see :meth:`_fp32_on_cpu`)."""
        fp32 = self._fp32_on_cpu(device)
        ctx = torch.autocast(device_type="cpu", enabled=False) if fp32 else contextlib.nullcontext()
        return ctx, fp32, self.packed_kind(device)

    def _prepare_graph(self, packed: PackedKind | None) -> None:
        if self._compiled_step is not None:
            prepare_for_graph(self.unet, packed)  # the copies up to date, the kind a constant of the graph
