"""The Diffusion Policy head: a FiLM-conditioned 1-D UNet denoising the action trajectory.

The noise schedulers come from diffusers: they are well kept, tested against the papers that define them, and the
same classes Diffusion Policy and ManiWAV use, so numbers stay comparable. Two rules keep them safe here:

- Training noise always goes through a DDPM scheduler built from the same betas, whatever sampler is selected:
  the forward process is the same for all of them, and DPM-Solver's ``add_noise`` depends on whatever inference
  timesteps were last set (its state), which must never leak into training.
- Schedulers are stateful (``set_timesteps``, DPM-Solver's step counter and model-output history), so every
  :meth:`DiffusionUnetHead.sample` call builds its own sampler from the stored config: concurrent calls (two
  threads, or an EMA copy next to the live model) cannot disturb each other.

The schedulers are plain attributes, not modules: nothing of theirs is in the state dict, which holds only the
UNet's weights. Their math runs in float32 outside autocast (the UNet itself may run under bf16 autocast).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import time
from typing import Any, Literal

import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler, DDPMScheduler, DPMSolverMultistepScheduler

from ..precision import native_bf16
from . import cpu_weights as packing
from .base import ActionHead
from .cpu_weights import PackedKind, packed_weights, prepare_for_graph
from .params import DiffusionUnetParams
from .unet1d import ConditionalUnet1D

log = logging.getLogger(__name__)

_SAMPLERS: dict[str, type] = {
    "ddim": DDIMScheduler,
    "ddpm": DDPMScheduler,
    "dpm_solver": DPMSolverMultistepScheduler,
}


@functools.lru_cache(maxsize=1)
def _cpu_has_native_bf16() -> bool:
    return native_bf16("cpu")[0]


def _planned_step(unet: ConditionalUnet1D, x: torch.Tensor, film_plan: list[torch.Tensor]) -> torch.Tensor:
    """One denoising step with its FiLM projections planned ahead: what ``compile_denoiser`` hands to torch.compile
    (a module-level function taking the UNet, so a copied head never calls into the original's weights)."""
    return unet(x, None, film_plan=film_plan).float()


def _randn(shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device) -> torch.Tensor:
    # drawn on the generator's own device, so a CPU generator gives the same numbers whatever the model's device
    gen_device = generator.device if generator is not None else device
    return torch.randn(shape, generator=generator, device=gen_device, dtype=torch.float32).to(device)


class DiffusionUnetHead(ActionHead):
    """Diffusion Policy: denoises ``[B, horizon, action_dim]`` from Gaussian noise, conditioned on ``cond``."""

    Params = DiffusionUnetParams
    params: DiffusionUnetParams  # (the base stores any ComponentParams)

    def __init__(self, params: DiffusionUnetParams | dict, *, action_dim: int, horizon: int, cond_dim: int):
        if not isinstance(params, DiffusionUnetParams):
            params = DiffusionUnetParams.model_validate(params)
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
        # plain attributes (not modules, not buffers): kept out of the state dict on purpose
        self._train_scheduler = DDPMScheduler(**self._scheduler_kwargs("ddpm"))
        self._sampler_cls = _SAMPLERS[params.scheduler]
        self._sampler_config = self._scheduler_kwargs(params.scheduler)
        self._compiled_step: Any = None  # set by compile_denoiser (opt-in)
        # which weight copies the loop's large convolutions use on a CPU (see packed_kind): "auto" (bf16 under
        # bf16 autocast on a native-bf16 CPU), "int8" (opt-in) or "fp32" (the reference the others are tested against)
        self.cpu_weights: Literal["auto", "fp32", "int8"] = "auto"

    # -- schedulers ------------------------------------------------------------------------------------
    def _scheduler_kwargs(self, kind: str) -> dict[str, Any]:
        p = self.params
        kw: dict[str, Any] = dict(
            num_train_timesteps=p.num_train_timesteps,
            beta_schedule=p.beta_schedule,
            beta_start=p.beta_start,
            beta_end=p.beta_end,
            prediction_type=p.prediction_type,
        )
        if kind == "ddpm":
            kw.update(clip_sample=p.clip_sample, clip_sample_range=1.0, variance_type="fixed_small")
        elif kind == "ddim":
            # as Diffusion Policy: the final step lands on the clean sample, timesteps start at 0
            kw.update(clip_sample=p.clip_sample, clip_sample_range=1.0, set_alpha_to_one=True, steps_offset=0)
        elif kind == "dpm_solver":
            # DPM-Solver++ has no clip_sample; thresholding with sample_max_value=1 is exactly a clip of the
            # predicted clean sample to [-1, 1] (the dynamic threshold is clamped to [1, 1])
            kw.update(thresholding=p.clip_sample, sample_max_value=1.0, algorithm_type="dpmsolver++")
        return kw

    def make_sampler(self, num_inference_steps: int | None = None, device: torch.device | str | None = None):
        """A fresh diffusers scheduler with its timesteps set: one per sampling call, never shared."""
        sched = self._sampler_cls(**self._sampler_config)
        sched.set_timesteps(num_inference_steps or self.params.num_inference_steps, device=device)
        return sched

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
        """Which packed weight copies the loop's large convolutions run on here (:mod:`.cpu_weights`), if any.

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

    # -- checks ----------------------------------------------------------------------------------------
    def _check_cond(self, cond: torch.Tensor) -> None:
        if cond.ndim != 2 or cond.shape[1] != self.cond_dim:
            raise ValueError(f"cond must have shape [B, {self.cond_dim}], got {tuple(cond.shape)}")

    # -- training --------------------------------------------------------------------------------------
    def compute_loss(
        self, cond: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        self._check_cond(cond)
        expected = (cond.shape[0], self.horizon, self.action_dim)
        if tuple(actions.shape) != expected:
            raise ValueError(f"actions must have shape {list(expected)}, got {list(actions.shape)}")
        device = actions.device
        clean = actions.float()
        noise = _randn(tuple(clean.shape), generator, device)
        gen_device = generator.device if generator is not None else device
        steps = torch.randint(
            0, self.params.num_train_timesteps, (clean.shape[0],), generator=generator, device=gen_device
        ).to(device)
        with torch.autocast(device_type=device.type, enabled=False):
            noisy = self._train_scheduler.add_noise(clean, noise, steps)  # type: ignore[attr-defined]  # diffusers' exported name resolves to a placeholder class for type checkers
        pred = self.unet(noisy, steps, cond)
        target = noise if self.params.prediction_type == "epsilon" else clean
        return F.mse_loss(pred.float(), target)

    # -- inference -------------------------------------------------------------------------------------
    @torch.no_grad()
    def sample(
        self,
        cond: torch.Tensor,
        generator: torch.Generator | None = None,
        num_inference_steps: int | None = None,
        reference: bool = False,
    ) -> torch.Tensor:
        """``reference=True`` runs the plain per-step UNet (the FiLM projections recomputed every step) that the
        default planned path is tested against."""
        self._check_cond(cond)
        if num_inference_steps is not None and not 1 <= num_inference_steps <= self.params.num_train_timesteps:
            raise ValueError(
                f"num_inference_steps must be in [1, {self.params.num_train_timesteps}], got {num_inference_steps}"
            )
        device = cond.device
        # the scheduler's timesteps and tables stay on the CPU whatever the model's device: diffusers indexes its
        # tables with them and compares them in Python, which on a GPU would wait for the queue ~6 times a step (94
        # times a DDIM-16 chunk, counted)
        sched = self.make_sampler(num_inference_steps, device="cpu")
        x = _randn((cond.shape[0], self.horizon, self.action_dim), generator, device) * sched.init_noise_sigma
        if reference:
            for t in sched.timesteps:
                out = self.unet(x, t, cond).float()
                with torch.autocast(device_type=device.type, enabled=False):
                    x = sched.step(out, t, x, generator=generator).prev_sample.float()
            return x
        fp32 = self._fp32_on_cpu(device)
        packed = self.packed_kind(device)
        ctx = torch.autocast(device_type="cpu", enabled=False) if fp32 else contextlib.nullcontext()
        with ctx:
            # the conditioning is fixed for the whole chunk: every FiLM projection is computed once, up front
            plan = self.unet.plan(sched.timesteps.to(device), cond.float() if fp32 else cond)
        if self._compiled_step is not None:
            prepare_for_graph(self.unet, packed)  # the copies up to date, the kind a constant of the graph
        for i, t in enumerate(sched.timesteps):
            with ctx, packed_weights(packed):
                out = self._denoise(x, plan[i])
            with torch.autocast(device_type=device.type, enabled=False):
                x = sched.step(out, t, x, generator=generator).prev_sample.float()
        return x

    def extra_repr(self) -> str:
        p = self.params
        return (
            f"scheduler={p.scheduler}, train_steps={p.num_train_timesteps}, "
            f"inference_steps={p.num_inference_steps}, prediction={p.prediction_type}"
        )
