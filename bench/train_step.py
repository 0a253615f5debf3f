"""The CPU profile's training step before and after its two speed changes, side by side.

Four variants train the CPU-profile policy on the same random batch: timm's 64-wide ResNet stems with the
per-tensor optimizer, EMA and clip loops (the step before 2026-12-15); the same stems with the fused/foreach
kernels; 16-wide stems with the fused kernels and the spectrogram's magnitude as a complex ``abs`` (the step
before the next change); and the profile as it ships (the magnitude as ``hypot`` of the real and imaginary
parts, the same values; timed on the same policy as the shipped one). Built in one process and timed in
interleaved rounds (so drift hits all alike), at the precision ``auto`` picks here and in fp32. Prints a markdown
table and writes it to --out.

    python bench/train_step.py --rounds 12 --out bench/train_step.md
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from pathlib import Path

import torch
from diffusers.training_utils import EMAModel

from soundact.benchmark.floors import cpu_label
from soundact.benchmark.policy_bench import autocast_for, fitted_policy, precisions_to_run, random_batch
from soundact.encoders.audio import stft_magnitude
from soundact.specs import load_spec
from soundact.train.step import clip_gradients, make_ema, make_optimizer

AUDIO_AND_VISION = ("resnet18", "stft_magnitude")  # the ResNets of `ours` under the CPU profile


def make_step(spec, precision: str, fast: bool):
    policy = fitted_policy(spec).train()
    policy.warm_up_augmentations()  # time the steady state, not the noise bank's filling
    params = [p for p in policy.parameters() if p.requires_grad]
    t = spec.training
    if fast:
        opt, ema = make_optimizer(params, t), make_ema(params, t)
        clip = lambda: clip_gradients(params, t.grad_clip)  # noqa: E731
    else:  # what the trainer did before: the per-tensor loops
        opt = torch.optim.AdamW(params, lr=t.lr, betas=t.betas, weight_decay=t.weight_decay)
        ema = EMAModel(params, decay=t.ema_max_decay, use_ema_warmup=True, power=t.ema_power, inv_gamma=1.0)
        clip = lambda: torch.nn.utils.clip_grad_norm_(params, t.grad_clip)  # noqa: E731
    data = random_batch(spec, t.batch_size, with_action=True)

    def step() -> None:
        with autocast_for(precision):
            loss = policy.compute_loss(data)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        clip()
        opt.step()
        ema.step(params)

    return step


@contextlib.contextmanager
def _complex_abs(on: bool):
    """The spectrogram's magnitude as ``z.abs()`` (before 2026-12-15, second change) while ``on``."""
    saved = stft_magnitude.magnitude
    if on:
        stft_magnitude.magnitude = lambda z: z.abs()
    try:
        yield
    finally:
        stft_magnitude.magnitude = saved


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument("--out", default="bench/train_step.md")
    a = ap.parse_args()
    spec = load_spec("ours", "cpu")
    wide = load_spec("ours", "cpu", {"components": {n: {"backbone": {"stem_width": None}} for n in AUDIO_AND_VISION}})
    lines = ["# Training step: the CPU profile before and after its speed changes\n",
             f"Written by `python bench/train_step.py --rounds {a.rounds}` on {cpu_label()}, torch "
             f"{torch.__version__}, {torch.get_num_threads()} threads: `{spec.name}` at batch {spec.training.batch_size}, "
             f"medians of {a.rounds} interleaved rounds after 2 warm-up steps each.\n",
             "| precision | 64-wide stems, per-tensor loops (s / step) | 64-wide stems, fused kernels | 16-wide stems, "
             "fused kernels, complex abs | as shipped (hypot) | speed-up, fused | speed-up, hypot | speed-up, all |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for precision in precisions_to_run(spec):
        shipped = make_step(spec, precision, True)
        # the magnitude's two forms on the same policy, so only the magnitude differs between them
        steps = {"loops": make_step(wide, precision, False), "fused": make_step(wide, precision, True),
                 "abs": shipped, "shipped": shipped}
        times: dict[str, list[float]] = {k: [] for k in steps}
        for k, f in steps.items():
            with _complex_abs(k == "abs"):
                f(), f()
        for _ in range(a.rounds):
            for k, f in steps.items():
                with _complex_abs(k == "abs"):
                    t0 = time.perf_counter()
                    f()
                    times[k].append(time.perf_counter() - t0)
        slow, fast, before, now = (statistics.median(times[k]) for k in ("loops", "fused", "abs", "shipped"))
        lines.append(f"| {precision} | {slow:.3f} | {fast:.3f} | {before:.3f} | {now:.3f} | {slow / fast:.2f}x | "
                     f"{before / now:.3f}x | {slow / now:.2f}x |")
        print(lines[-1], flush=True)
    Path(a.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
