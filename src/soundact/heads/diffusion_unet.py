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

from typing import Any

import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler, DDPMScheduler, DPMSolverMultistepScheduler

from ..accel.packed_conv import packed_weights
from .params import DiffusionUnetParams
from .unet_head import UnetHead, blend_prefix, per_step_weight, randn

_SAMPLERS: dict[str, type] = {
    "ddim": DDIMScheduler,
    "ddpm": DDPMScheduler,
    "dpm_solver": DPMSolverMultistepScheduler,
}


class DiffusionUnetHead(UnetHead):
    """Diffusion Policy: denoises ``[B, horizon, action_dim]`` from Gaussian noise, conditioned on ``cond``."""

    Params = DiffusionUnetParams
    params: DiffusionUnetParams  # (the base stores any ComponentParams)

    def __init__(self, params: DiffusionUnetParams | dict, *, action_dim: int, horizon: int, cond_dim: int):
        super().__init__(params, action_dim=action_dim, horizon=horizon, cond_dim=cond_dim)
        # plain attributes (not modules, not buffers): kept out of the state dict on purpose
        self._train_scheduler = DDPMScheduler(**self._scheduler_kwargs("ddpm"))
        self._sampler_cls = _SAMPLERS[self.params.scheduler]
        self._sampler_config = self._scheduler_kwargs(self.params.scheduler)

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

    # -- training --------------------------------------------------------------------------------------
    def compute_loss(
        self, cond: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        self._check_actions(cond, actions)
        device = actions.device
        clean = actions.float()
        noise = randn(tuple(clean.shape), generator, device)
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
        prefix: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
        prefix_weight: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``reference=True`` runs the plain per-step UNet (the FiLM projections recomputed every step) that the
        default planned path is tested against. ``prefix`` [B, d, action_dim]: the first ``d`` actions are given
        (already committed, for real-time chunking): after every step they are put back at that step's noise level
        (inpainting, with one fixed noise draw), and they come out exactly; ``prefix_weight`` [d] softens that per
        step (:func:`~.unet_head.blend_prefix`). ``noise`` [B, horizon, action_dim]: the
        starting noise, instead of a draw (with a deterministic sampler the trajectory is then a function of it:
        what distillation pairs with it)."""
        self._check_cond(cond)
        hold, weight = self.check_prefix(prefix, cond.shape[0], cond.device, prefix_weight)
        if num_inference_steps is not None and not 1 <= num_inference_steps <= self.params.num_train_timesteps:
            raise ValueError(
                f"num_inference_steps must be in [1, {self.params.num_train_timesteps}], got {num_inference_steps}"
            )
        device = cond.device
        # the scheduler's timesteps and tables stay on the CPU whatever the model's device: diffusers indexes its
        # tables with them and compares them in Python, which on a GPU would wait for the queue ~6 times a step (94
        # times a DDIM-16 chunk, counted)
        sched = self.make_sampler(num_inference_steps, device="cpu")
        shape = (cond.shape[0], self.horizon, self.action_dim)
        if noise is not None and tuple(noise.shape) != shape:
            raise ValueError(f"noise must have shape {list(shape)}, got {list(noise.shape)}")
        start = randn(shape, generator, device) if noise is None else noise.to(device=device, dtype=torch.float32)
        x = start * sched.init_noise_sigma
        noise = x.clone() if hold is not None else None
        timesteps = list(sched.timesteps)
        weight = per_step_weight(weight, len(timesteps))
        if reference:
            for i, t in enumerate(timesteps):
                out = self.unet(x, t, cond).float()
                with torch.autocast(device_type=device.type, enabled=False):
                    x = sched.step(out, t, x, generator=generator).prev_sample.float()
                x = self._inpaint(x, hold, weight, noise, timesteps, i)
            return x
        ctx, fp32, packed = self._loop_context(device)
        with ctx:
            # the conditioning is fixed for the whole chunk: every FiLM projection is computed once, up front
            plan = self.unet.plan(sched.timesteps.to(device), cond.float() if fp32 else cond)
        self._prepare_graph(packed)
        for i, t in enumerate(sched.timesteps):
            with ctx, packed_weights(packed):
                out = self._denoise(x, plan[i])
            with torch.autocast(device_type=device.type, enabled=False):
                x = sched.step(out, t, x, generator=generator).prev_sample.float()
            x = self._inpaint(x, hold, weight, noise, timesteps, i)
        return x

    def _inpaint(self, x: torch.Tensor, hold: torch.Tensor | None, weight: torch.Tensor | None,
                 noise: torch.Tensor | None, timesteps: list, i: int) -> torch.Tensor:
        """After step ``i``: the committed prefix at the noise level of the next timestep (clean after the last)."""
        if hold is None or hold.shape[1] == 0:
            return x
        assert noise is not None
        d = hold.shape[1]
        if i + 1 == len(timesteps):
            return blend_prefix(x, hold, weight)
        t = torch.as_tensor([int(timesteps[i + 1])] * x.shape[0])
        with torch.autocast(device_type=x.device.type, enabled=False):
            target = self._train_scheduler.add_noise(hold, noise[:, :d], t.to(x.device))  # type: ignore[attr-defined]
        return blend_prefix(x, target, weight)

    def extra_repr(self) -> str:
        p = self.params
        return (
            f"scheduler={p.scheduler}, train_steps={p.num_train_timesteps}, "
            f"inference_steps={p.num_inference_steps}, prediction={p.prediction_type}"
        )
