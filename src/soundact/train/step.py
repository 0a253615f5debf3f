"""One optimizer step, and the optimizer and EMA it uses: the trainer's step and the benchmark's are this one
function, so ``soundact bench``'s training figure measures what ``soundact train`` runs."""

from __future__ import annotations

from typing import Any

import torch


def make_optimizer(params: list[torch.nn.Parameter], t: Any) -> torch.optim.AdamW:
    """AdamW with the spec's settings; its fused kernel (one pass over all parameters, the same update rule) on the
    devices that have one. With ~250 parameter tensors in the CPU profile, the per-tensor loop is ~10 % of a step."""
    fused = bool(params) and all(p.device.type in ("cpu", "cuda") and p.is_floating_point() for p in params)
    return torch.optim.AdamW(params, lr=t.lr, betas=t.betas, weight_decay=t.weight_decay, fused=fused or None)


def make_ema(params: list[torch.nn.Parameter], t: Any):
    """diffusers' EMA of the weights (Diffusion Policy's warm-up schedule), updated with torch's foreach kernels."""
    from diffusers.training_utils import EMAModel

    return EMAModel(params, decay=t.ema_max_decay, use_ema_warmup=True, power=t.ema_power, inv_gamma=1.0,
                    foreach=True)


def match_state_layouts(optimizer: torch.optim.Optimizer) -> int:
    """Give each optimizer state tensor its parameter's memory layout; returns how many changed. torch's fused CPU
    AdamW walks a parameter, its gradient and its state through memory in step, so a state saved by a run whose
    encoders were laid out otherwise (channels-last in fp32 on x86, :func:`prepare_for_cpu_training`; contiguous
    elsewhere) would be paired with the wrong elements, silently."""
    changed = 0
    for group in optimizer.param_groups:
        for p in group["params"]:
            state = optimizer.state.get(p, {})
            for key, value in state.items():
                if torch.is_tensor(value) and value.shape == p.shape and value.stride() != p.stride():
                    state[key] = torch.empty_like(p, dtype=value.dtype).copy_(value)
                    changed += 1
    return changed


def clip_gradients(params: list[torch.nn.Parameter], max_norm: float) -> torch.Tensor:
    """The global gradient-norm clip, through the foreach kernels on every device (torch's default uses them on
    CUDA only)."""
    return torch.nn.utils.clip_grad_norm_(params, max_norm, foreach=True)


def optimizer_step(model: torch.nn.Module, batch: dict[str, torch.Tensor], *, optimizer: torch.optim.Optimizer,
                   params: list[torch.nn.Parameter], ema: Any, grad_clip: float, bf16: bool,
                   schedule: Any = None) -> torch.Tensor:
    """The loss of ``model(batch)`` (under bf16 autocast where ``bf16``), backward, the gradient clip, the optimizer
    and learning-rate schedule steps, then the EMA; returns the loss (detached). ``batch`` is on the model's
    device already."""
    device_type = next(iter(batch.values())).device.type
    with torch.autocast(device_type, dtype=torch.bfloat16, enabled=bf16):
        loss = model(batch)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    clip_gradients(params, grad_clip)
    optimizer.step()
    if schedule is not None:
        schedule.step()
    ema.step(params)
    return loss.detach()
