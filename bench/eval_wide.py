"""Evaluate a checkpoint on more episodes than a setting's ten: fresh scenarios drawn like the training ones.

The paper's in-distribution setting is ten fixed episodes, so its SR moves in steps of 0.1 and a single miss is
the difference between 0.9 and 0.8. This draws N scenarios from the training distribution with seeds the demo
never used (from 100000 on) and prints SR / PSR with a 95 % Wilson interval, per side.

    python bench/eval_wide.py runs/demo/policy --episodes 40

``--int8`` runs the diffusion head on int8 weight copies (``head.cpu_weights = "int8"``). ``--pack-every-layer``
puts every convolution of the head on its packed copy (normally only layers of 512 k weights and more, which the
CPU profile's head does not have), to see what the rounding does to success on a trained policy; without
``--int8`` that copy is bf16, and only where the loop would use it (bf16 precision on a native-bf16 CPU).
``--compile`` runs the head's compiled step (``soundact eval --compile``), on those copies where they are used.
"""

from __future__ import annotations

import argparse

from soundact.accel import packed_conv as cpu_weights
from soundact.checkpoint import load_policy
from soundact.experiments.evaluate import evaluate
from soundact.experiments.stats import wilson
from soundact.sim.scenarios import sample_training_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--first-seed", type=int, default=100_000)
    ap.add_argument("--int8", action="store_true")
    ap.add_argument("--pack-every-layer", action="store_true")
    ap.add_argument("--compile", action="store_true")
    a = ap.parse_args()
    if a.pack_every_layer:
        cpu_weights.MIN_PACKED_NUMEL = 0
    policy = load_policy(a.checkpoint)
    if a.int8:
        policy.head.cpu_weights = "int8"
    if a.compile:
        print(f"compiled the denoising step in {policy.compile_for_inference('cpu'):.1f} s")
    scenarios = [sample_training_scenario(a.first_seed + i, side=("left", "right")[i % 2]) for i in range(a.episodes)]
    report = evaluate(policy, "in_distribution", scenarios=scenarios, progress=False)
    n = len(report.episodes)
    for label, key in (("SR", "success"), ("PSR", "precise_success")):
        k = sum(getattr(e, key) for e in report.episodes)
        lo, hi = wilson(k, n)
        print(f"{label} {k / n:.2f} ({k}/{n}; 95 % interval {lo:.2f}-{hi:.2f})")
    for side in ("left", "right"):
        eps = [e for s, e in zip(scenarios, report.episodes) if s.clock_side == side]
        print(f"  {side}: SR {sum(e.success for e in eps)}/{len(eps)}")


if __name__ == "__main__":
    main()
