"""The per-head bench's chunk (encode + head.sample, batch 1) of ours@cpu in the default memory layout against the
layout ``load_policy`` gives every evaluated policy (``prepare_for_inference``: channels-last ResNet encoders on
x86), the same weights, rounds taken in turn: what that layout is worth, and why ``soundact bench`` must time
policies laid out as evaluation runs them (a bench that skips the step reports a layout nobody runs).

    python bench/layout_ab.py [--rounds 40]

Prints a Markdown table (precision, head, layout, median ms) and the largest difference between the two layouts'
chunks from the same noise, which must be float rounding only.
"""

from __future__ import annotations

import argparse
import time

import torch

from soundact.accel import prepare_for_inference
from soundact.benchmark.floors import cpu_label, median
from soundact.benchmark.head_steps import with_head
from soundact.benchmark.policy_bench import autocast_for, fitted_policy, random_batch
from soundact.policy import SoundActPolicy
from soundact.specs import load_spec

HEADS = (("flow", 1), ("flow", 2), ("ddim", 16))
LAYOUTS = ("default layout", "prepared (load_policy)")


def build() -> dict[tuple[str, int, str], tuple[SoundActPolicy, dict]]:
    base = load_spec("ours", "cpu")
    built = {}
    for sampler, steps in HEADS:
        spec = with_head(base, sampler, steps)
        plain = fitted_policy(spec, "cpu").eval()
        prepared = fitted_policy(spec, "cpu").eval()
        prepared.load_state_dict(plain.state_dict())
        prepare_for_inference(prepared, "cpu")
        obs = random_batch(spec, 1, device="cpu")
        built[(sampler, steps, LAYOUTS[0])] = (plain, obs)
        built[(sampler, steps, LAYOUTS[1])] = (prepared, obs)
    return built


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=40, choices=range(1, 10001), metavar="N")
    args = ap.parse_args()
    print(f"{cpu_label()}, {torch.get_num_threads()} threads, {args.rounds} rounds\n")
    built = build()
    print("| precision | head | layout | chunk ms |\n|---|---|---|---:|")
    notes = []
    for precision in ("fp32", "bf16"):
        times: dict = {k: [] for k in built}
        with torch.no_grad():
            for policy, obs in built.values():  # warm-up
                with autocast_for(precision, "cpu"):
                    policy.predict_action_chunk(obs)
            for _ in range(args.rounds):
                for key, (policy, obs) in built.items():
                    with autocast_for(precision, "cpu"):
                        t0 = time.perf_counter()
                        policy.head.sample(policy.encode(obs))
                        times[key].append(time.perf_counter() - t0)
            for sampler, steps in HEADS:
                (a, obs), (b, _) = (built[(sampler, steps, lay)] for lay in LAYOUTS)
                with autocast_for(precision, "cpu"):
                    chunks = [p.predict_action_chunk(obs, generator=torch.Generator().manual_seed(1)) for p in (a, b)]
                notes.append(f"- {precision}, {sampler} {steps}: the layouts' chunks differ by at most "
                             f"{(chunks[0] - chunks[1]).abs().max().item():.1e}")
        for (sampler, steps, layout), v in times.items():
            print(f"| {precision} | {sampler} {steps} | {layout} | {1e3 * median(v):.1f} |")
    print("\n" + "\n".join(notes))


if __name__ == "__main__":
    main()
