"""Where a paper-size training step goes on a GPU: the host's time against the device's, and the top operators.

    python bench/gpu/train_profile.py --device cuda --out train-profile.txt

One step as the trainer takes it (the batch copied from pinned host memory, forward loss with the augmentations,
backward, clipping, AdamW, EMA) on random data of `ours`'s shapes at its batch of 64, under the precision `auto`
picks. After warm-up steps, torch's profiler records a few; the summary says how busy the GPU was (its kernels'
time over the wall time): a step far from busy is bound by the host (Python, the augmentations' host work, waits
for values read back), not by the GPU. Prints the summary and two operator tables and writes them to --out.
"""

from __future__ import annotations

import argparse
import time

import torch
from torch.profiler import ProfilerActivity, profile

from soundact.benchmark.floors import synchronizer
from soundact.benchmark.policy_bench import fitted_policy, random_batch, training_step
from soundact.precision import choose_precision
from soundact.specs import load_spec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--spec", default="ours")
    ap.add_argument("--batch", type=int, help="default: the spec's")
    ap.add_argument("--steps", type=int, default=5, help="profiled steps (after 3 warm-up steps)")
    ap.add_argument("--out")
    a = ap.parse_args()
    device = torch.device(a.device)
    spec = load_spec(a.spec)
    batch = a.batch or spec.training.batch_size
    precision = choose_precision(spec.training.precision, device).precision
    policy = fitted_policy(spec, device).train()
    policy.warm_up_augmentations()
    train = training_step(policy, spec, precision, device)
    host = random_batch(spec, batch, with_action=True)
    if device.type == "cuda":
        host = {k: v.pin_memory() for k, v in host.items()}
    sync = synchronizer(device)

    def step() -> None:
        train({k: v.to(device, non_blocking=True) for k, v in host.items()})  # copied over as Trainer.step does

    for _ in range(3):
        step()
    sync()
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device.type == "cuda" else [])
    with profile(activities=activities) as prof:
        start = time.perf_counter()
        for _ in range(a.steps):
            step()
        sync()
        wall = (time.perf_counter() - start) / a.steps
    events = prof.key_averages()
    device_us = sum(getattr(e, "self_device_time_total", 0) or 0 for e in events) / a.steps
    lines = [f"{spec.name} at batch {batch}, {precision}, on {device}"
             + (f" ({torch.cuda.get_device_name(device)})" if device.type == "cuda" else "")
             + f", torch {torch.__version__}",
             f"wall time per step: {1e3 * wall:.1f} ms (under the profiler, which adds some)",
             f"device kernels per step: {device_us / 1e3:.1f} ms, busy {100 * device_us / 1e6 / wall:.0f} % of the wall time"
             if device.type == "cuda" else "device kernels: none (a CPU run)", ""]
    if device.type == "cuda":
        lines += ["top operators by the GPU's own time:",
                  events.table(sort_by="self_device_time_total", row_limit=20, max_name_column_width=60), ""]
    lines += ["top operators by the host's own time:",
              events.table(sort_by="self_cpu_time_total", row_limit=20, max_name_column_width=60)]
    text = "\n".join(lines)
    print(text)
    if a.out:
        with open(a.out, "w") as fh:
            fh.write(text + "\n")


if __name__ == "__main__":
    main()
