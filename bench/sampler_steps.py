"""Which denoising schedules keep a trained policy's success: SR on fresh episodes and head time per chunk.

The head's sampler is swapped on the loaded checkpoint (the UNet is the same: every diffusers sampler here runs
the model trained with the DDPM forward process), then each variant runs the same N fresh in-distribution
episodes as bench/eval_wide.py. Prints a markdown table (with 95 % Wilson intervals) and writes it to --out.

    python bench/sampler_steps.py runs/demo/policy --episodes 40 --out bench/sampler_steps.md

Several checkpoints (one per training seed, say) are run one after another on the same episodes, and a last table
pools each sampler's episodes over them; ``--variants ddim:16 dpm_solver:4`` picks the samplers. ``flow:N`` is a
flow-matching head (``flow_unet``) in N Euler steps: it applies to flow checkpoints, the diffusers samplers to
diffusion ones, and each checkpoint runs the variants of its kind.
"""

from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path

import torch

from soundact.benchmark.floors import cpu_label
from soundact.checkpoint import load_policy
from soundact.experiments.evaluate import evaluate
from soundact.experiments.stats import wilson
from soundact.heads.diffusion_unet import _SAMPLERS
from soundact.heads.flow_unet import FlowUnetHead
from soundact.precision import inference_precision
from soundact.sim.scenarios import sample_training_scenario

VARIANTS = [("ddim", 16), ("ddim", 8), ("dpm_solver", 8), ("dpm_solver", 4)]


def with_sampler(policy, scheduler: str, steps: int):
    p = copy.deepcopy(policy)
    if scheduler == "flow":
        p.set_inference_steps(steps)
        return p
    head = p.head
    head.params = head.params.model_copy(update={"scheduler": scheduler, "num_inference_steps": steps})
    head._sampler_cls = _SAMPLERS[scheduler]
    head._sampler_config = head._scheduler_kwargs(scheduler)
    return p


def head_ms(policy, repeats: int = 9) -> float:
    cond = torch.randn(1, policy.head.cond_dim)
    choice = inference_precision(policy.spec.training.precision, "cpu")
    ts = []
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=choice.bf16):
        policy.head.sample(cond)
        for _ in range(repeats):
            t = time.perf_counter()
            policy.head.sample(cond)
            ts.append(time.perf_counter() - t)
    return 1e3 * sorted(ts)[repeats // 2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--variants", nargs="+", metavar="SAMPLER:STEPS",
                    help="default: " + " ".join(f"{s}:{n}" for s, n in VARIANTS))
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--first-seed", type=int, default=100_000)
    ap.add_argument("--out", default="bench/sampler_steps.md")
    a = ap.parse_args()
    variants = VARIANTS if not a.variants else [(v.split(":")[0], int(v.split(":")[1])) for v in a.variants]
    for scheduler, _ in variants:
        if scheduler not in (*_SAMPLERS, "flow"):
            ap.error(f"unknown sampler {scheduler!r}; known: {', '.join(_SAMPLERS)}, flow")
    scenarios = [sample_training_scenario(a.first_seed + i, side=("left", "right")[i % 2]) for i in range(a.episodes)]
    header = ["| checkpoint | sampler | steps | head ms / chunk | SR | 95 % interval | PSR |",
              "| --- | --- | ---: | ---: | ---: | --- | ---: |"]
    rows, pooled = list(header), {v: [0, 0, 0] for v in variants}
    for checkpoint in a.checkpoints:
        base = load_policy(checkpoint).eval()
        flow_head = isinstance(base.head, FlowUnetHead)
        for scheduler, steps in variants:
            if (scheduler == "flow") != flow_head:
                continue  # a variant of the other head kind
            policy = with_sampler(base, scheduler, steps)
            ms = head_ms(policy)
            report = evaluate(policy, "in_distribution", scenarios=scenarios, progress=False)
            n = len(report.episodes)
            k = sum(e.success for e in report.episodes)
            kp = sum(e.precise_success for e in report.episodes)
            for i, x in enumerate((k, kp, n)):
                pooled[(scheduler, steps)][i] += x
            lo, hi = wilson(k, n)
            rows.append(f"| {checkpoint} | {scheduler} | {steps} | {ms:.1f} | {k / n:.2f} ({k}/{n}) | {lo:.2f}-{hi:.2f} "
                        f"| {kp / n:.2f} |")
            print(rows[-1], flush=True)
    if len(a.checkpoints) > 1:
        rows += ["", "Pooled over the checkpoints:", "", "| sampler | steps | SR | 95 % interval | PSR |",
                 "| --- | ---: | ---: | --- | ---: |"]
        for (scheduler, steps), (k, kp, n) in pooled.items():
            if not n:
                continue
            lo, hi = wilson(k, n)
            rows.append(f"| {scheduler} | {steps} | {k / n:.2f} ({k}/{n}) | {lo:.2f}-{hi:.2f} | {kp / n:.2f} |")
    command = " ".join(["python bench/sampler_steps.py", *a.checkpoints, "--episodes", str(a.episodes)]
                       + (["--variants", *a.variants] if a.variants else []))
    text = (f"# Sampler steps against success\n\nWritten by `{command}` on {cpu_label()}: {a.episodes} fresh in-distribution episodes (seeds from "
            f"{a.first_seed}), the same for every row; head time at batch 1, median of 9.\n\n" + "\n".join(rows) + "\n")
    Path(a.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
