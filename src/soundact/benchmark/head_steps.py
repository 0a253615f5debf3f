"""The chunk at batch 1 with each head at each step count, side by side: the paper's DDIM 16, DPM-Solver++ 4, and the
flow head at 1, 2 and 4 Euler steps (the one- and two-step heads of ``flow_unet`` and ``soundact distill``).

Each variant is the same spec with only its head changed, random weights and a fitted normaliser (speed does not
depend on training). Timed in interleaved rounds, every variant once a round, so a machine's drift hits them alike;
each figure is the median over the rounds. The chunk is ``predict_action_chunk`` (the encoders, the fusion and the
head); the head is its ``sample`` alone. ``soundact bench`` reports them, with the ratio to DDIM 16 of the same spec
and precision, and beside LeRobot's DiffusionPolicy where it ran.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from ..accel import prepare_for_inference
from ..specs import PolicySpec, resolve_spec
from .floors import median, synchronizer
from .policy_bench import autocast_for, fitted_policy, precisions_to_run, random_batch

# (sampler, network evaluations): the first is the reference every ratio is taken against
VARIANTS: tuple[tuple[str, int], ...] = (("ddim", 16), ("dpm_solver", 4), ("flow", 1), ("flow", 2), ("flow", 4))
REFERENCE = VARIANTS[0]


@dataclass
class HeadTiming:
    spec: str  # the base spec's name (its head replaced per variant)
    precision: str
    sampler: str  # ddim, dpm_solver or flow
    steps: int
    chunk_ms: float
    head_ms: float


def with_head(spec: PolicySpec, sampler: str, steps: int) -> PolicySpec:
    """``spec`` with its UNet head sampled by ``sampler`` in ``steps`` (a ``flow_unet`` head for ``"flow"``, the
    same UNet); everything else unchanged."""
    data = spec.model_dump(mode="json")
    params = {k: v for k, v in data["head"]["params"].items()
              if k in ("down_dims", "kernel_size", "n_groups", "step_embed_dim")}
    if sampler == "flow":
        data["head"] = {"name": "flow_unet", "params": {**params, "num_inference_steps": steps}}
    else:
        data["head"] = {"name": "diffusion_unet",
                        "params": {**data["head"]["params"], "scheduler": sampler, "num_inference_steps": steps}}
    return resolve_spec(data, f"{spec.name} ({sampler} {steps})")


def head_step_timings(specs: list[PolicySpec], *, rounds: int = 5, device: str | torch.device = "cpu",
                      log=print) -> list[HeadTiming]:
    """Every spec of ``specs`` (each with a UNet head) at every variant and every precision the device runs."""
    device = torch.device(device)
    sync = synchronizer(device)
    out: list[HeadTiming] = []
    for spec in specs:
        built = {}
        for sampler, steps in VARIANTS:
            variant = with_head(spec, sampler, steps)
            policy = fitted_policy(variant, device).eval()
            prepare_for_inference(policy, device)  # the layouts load_policy gives every evaluated policy
            built[(sampler, steps)] = (policy, random_batch(variant, 1, device=device))
        for precision in precisions_to_run(spec, device):
            log(f"{spec.name} ({precision}): the chunk with each head, {rounds} rounds ...")
            chunk: dict = {v: [] for v in VARIANTS}
            head: dict = {v: [] for v in VARIANTS}
            with torch.no_grad():
                for policy, obs in built.values():  # warm-up
                    with autocast_for(precision, device):
                        policy.predict_action_chunk(obs)
                for _ in range(rounds):
                    for v, (policy, obs) in built.items():
                        with autocast_for(precision, device):
                            sync()
                            t0 = time.perf_counter()
                            cond = policy.encode(obs)
                            sync()
                            t1 = time.perf_counter()
                            policy.head.sample(cond)
                            sync()
                            t2 = time.perf_counter()
                        chunk[v].append(t2 - t0)
                        head[v].append(t2 - t1)
            out += [HeadTiming(spec.name, precision, v[0], v[1], 1e3 * median(chunk[v]), 1e3 * median(head[v]))
                    for v in VARIANTS]
    return out


def reference_of(timings: list[HeadTiming], t: HeadTiming) -> HeadTiming:
    """The DDIM 16 row of ``t``'s spec and precision."""
    return next(r for r in timings if (r.spec, r.precision, r.sampler, r.steps) == (t.spec, t.precision, *REFERENCE))


__all__ = ["REFERENCE", "VARIANTS", "HeadTiming", "head_step_timings", "reference_of", "with_head"]
