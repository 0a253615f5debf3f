"""The flow-matching head: the same FiLM UNet, trained to predict the velocity of a straight path from noise to the
action trajectory, and sampled by solving that ODE in a few steps.

The path (rectified flow / conditional flow matching): ``x_t = (1 - t) * noise + t * actions`` for ``t`` in [0, 1],
so ``t = 0`` is pure noise and ``t = 1`` the trajectory; its velocity ``actions - noise`` is the UNet's target. A
straight path is what lets one or two solver steps land near the data, where a diffusion sampler's curved path
needs eight or more (the few-step policies of the field: flow-matching policies, pi0, and the consistency /
one-step distillations they are compared with).

Which times training sees matters most for few steps. ``time_sampling = "u_shaped"`` (the default) draws ``t`` from
a density proportional to ``cosh(a (t - 1/2))``: more weight at both ends, where a one- or two-step solver
evaluates the network (t = 0, and close to 1 for the last step's target), as Lee, Lin and Kalantidis (2024,
"Improving the training of rectified flows") found best for few-step sampling. ``"beta"`` is pi0's choice (the
noisy end favoured: ``t = 1 - 0.999 u`` with ``u ~ Beta(1.5, 1)``), ``"uniform"`` plain rectified flow.

The UNet's step embedding reads ``t * TIME_SCALE``, so its sinusoid frequencies cover the unit interval as they
cover a diffusion schedule's integer steps.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from ..accel.packed_conv import packed_weights
from .params import MAX_FLOW_STEPS, FlowUnetParams
from .unet_head import UnetHead, blend_prefix, per_step_weight, randn

TIME_SCALE = 1000.0


def sample_times(n: int, how: str, a: float, generator: torch.Generator | None, device: torch.device) -> torch.Tensor:
    """``n`` training times in [0, 1] drawn by the rule ``how`` (see the module docstring)."""
    gen_device = generator.device if generator is not None else device
    u = torch.rand(n, generator=generator, device=gen_device, dtype=torch.float32)
    if how == "uniform":
        t = u
    elif how == "u_shaped":  # the inverse of the CDF of cosh(a (t - 1/2)) on [0, 1]
        t = 0.5 + torch.asinh((2 * u - 1) * math.sinh(a / 2)) / a
    elif how == "beta":  # u ~ Beta(1.5, 1) by inversion: its CDF is u^1.5
        t = 1.0 - 0.999 * u.pow(1 / 1.5)
    else:  # pragma: no cover - the params' Literal rules it out
        raise ValueError(f"unknown time_sampling {how!r}")
    return t.clamp(0.0, 1.0).to(device)


class FlowUnetHead(UnetHead):
    """Flow matching on the FiLM UNet: ``[B, horizon, action_dim]`` from noise in ``num_inference_steps`` steps."""

    Params = FlowUnetParams
    params: FlowUnetParams

    def compute_loss(self, cond: torch.Tensor, actions: torch.Tensor,
                     generator: torch.Generator | None = None) -> torch.Tensor:
        self._check_actions(cond, actions)
        noise = randn(tuple(actions.shape), generator, actions.device)
        return self.pair_loss(cond, noise, actions, generator)

    def pair_loss(self, cond: torch.Tensor, noise: torch.Tensor, data: torch.Tensor,
                  generator: torch.Generator | None = None) -> torch.Tensor:
        """The flow-matching loss on given (noise, trajectory) pairs: independent draws in training, a teacher's
        sample from that very noise in distillation (reflow: the coupled pairs make the paths straight)."""
        self._check_actions(cond, data)
        if noise.shape != data.shape:
            raise ValueError(f"noise must have the trajectory's shape {list(data.shape)}, got {list(noise.shape)}")
        data, noise = data.float(), noise.float()
        t = sample_times(data.shape[0], self.params.time_sampling, self.params.u_shape, generator, data.device)
        x_t = (1 - t[:, None, None]) * noise + t[:, None, None] * data
        velocity = self.unet(x_t, t * TIME_SCALE, cond)
        return F.mse_loss(velocity.float(), data - noise)

    def solver_times(self, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(the times each network evaluation reads, the step boundaries ``0 = t_0 < ... < t_steps = 1``)."""
        edges = torch.linspace(0.0, 1.0, steps + 1)
        if self.params.solver == "euler":
            return edges[:-1], edges
        mids = (edges[:-1] + edges[1:]) / 2
        return torch.stack([edges[:-1], mids], dim=1).reshape(-1), edges

    @torch.no_grad()
    def sample(self, cond: torch.Tensor, generator: torch.Generator | None = None,
               num_inference_steps: int | None = None, reference: bool = False,
               prefix: torch.Tensor | None = None, noise: torch.Tensor | None = None,
               prefix_weight: torch.Tensor | None = None) -> torch.Tensor:
        """``num_inference_steps`` solver steps (default the params'). ``prefix`` [B, d, action_dim]: the first
        ``d`` actions are given (already committed): they are held on the path (inpainted) at every step and come
        out exactly; ``prefix_weight`` [d] softens that per step (:func:`~.unet_head.blend_prefix`).
        ``reference=True`` runs the plain UNet each evaluation (the FiLM projections recomputed), which the planned
        path is tested against."""
        self._check_cond(cond)
        steps = self.params.num_inference_steps if num_inference_steps is None else num_inference_steps
        if not isinstance(steps, int) or not 1 <= steps <= MAX_FLOW_STEPS:
            raise ValueError(f"num_inference_steps must be an int in [1, {MAX_FLOW_STEPS}], got {steps!r}")
        device = cond.device
        shape = (cond.shape[0], self.horizon, self.action_dim)
        if noise is not None and tuple(noise.shape) != shape:
            raise ValueError(f"noise must have shape {list(shape)}, got {list(noise.shape)}")
        noise = randn(shape, generator, device) if noise is None else noise.to(device=device, dtype=torch.float32)
        hold, weight = self.check_prefix(prefix, cond.shape[0], device, prefix_weight)
        final_kept = None if weight is None else (weight == 1).float()
        weight = per_step_weight(weight, steps)  # x is blended once per step (a midpoint only reads it)
        times, edges = self.solver_times(steps)
        ctx, fp32, packed = self._loop_context(device)
        if reference:
            def velocity(x: torch.Tensor, k: int) -> torch.Tensor:
                return self.unet(x, times[k].to(device) * TIME_SCALE, cond).float()
        else:
            with ctx:  # the conditioning is fixed for the whole chunk: every FiLM projection computed once
                plan = self.unet.plan((times * TIME_SCALE).to(device), cond.float() if fp32 else cond)
            self._prepare_graph(packed)

            def velocity(x: torch.Tensor, k: int) -> torch.Tensor:
                with ctx, packed_weights(packed):
                    return self._denoise(x, plan[k])

        def held(x: torch.Tensor, t: float) -> torch.Tensor:  # x with the prefix where its path is at time t
            return x if hold is None else blend_prefix(x, (1 - t) * noise[:, : hold.shape[1]] + t * hold, weight)

        x = held(noise, 0.0)
        per_step = 1 if self.params.solver == "euler" else 2
        for i in range(steps):  # the solver's arithmetic in fp32: the velocities come out as fp32
            dt = float(edges[i + 1] - edges[i])
            v = velocity(x, per_step * i)
            if per_step == 2:
                half = held(x + 0.5 * dt * v, float(edges[i]) + 0.5 * dt)
                v = velocity(half, per_step * i + 1)
            x = held(x + dt * v, float(edges[i + 1]))
        if self.params.clip_sample:
            x = x.clamp(-1.0, 1.0)
        if hold is not None:  # exactly what was committed where it is kept, clip or not (soft steps: as they are)
            x = blend_prefix(x, hold, final_kept)
        return x

    def extra_repr(self) -> str:
        p = self.params
        return f"flow, solver={p.solver}, inference_steps={p.num_inference_steps}, time_sampling={p.time_sampling}"
