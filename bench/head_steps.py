"""The chunk at batch 1 with each head at each step count, side by side: DDIM 16 (the paper's sampler), DPM-Solver++ 4,
and the flow head in 1, 2 and 4 Euler steps, for the paper-size spec and the CPU profile.

The same measurement as `soundact bench`'s section "The chunk with each head and step count"
(:mod:`soundact.benchmark.head_steps`), alone and without the rest of the bench: random weights, interleaved
rounds, medians, fp32 and bf16 where this CPU runs it natively. Prints the table (each row's ratio to DDIM 16 of the
same spec and precision) and writes it to --out with the CPU.

    python bench/head_steps.py [--rounds 5] [--out docs/results/head-steps.md]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from soundact.benchmark.floors import cpu_label
from soundact.benchmark.head_steps import head_step_timings, reference_of
from soundact.specs import load_spec

OUT = Path(__file__).resolve().parents[1] / "docs" / "results" / "head-steps.md"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", default=str(OUT))
    a = ap.parse_args()
    specs = [load_spec("ours"), load_spec("ours", "cpu")]
    timings = head_step_timings(specs, rounds=a.rounds)
    lines = ["| spec | precision | head | steps | chunk ms | head ms | chunk vs DDIM 16 | head vs DDIM 16 |",
             "|---|---|---|---:|---:|---:|---:|---:|"]
    for t in timings:
        ref = reference_of(timings, t)
        lines.append(f"| {t.spec} | {t.precision} | {t.sampler} | {t.steps} | {t.chunk_ms:.1f} | {t.head_ms:.1f} | "
                     f"{ref.chunk_ms / t.chunk_ms:.2f}x | {ref.head_ms / t.head_ms:.2f}x |")
    text = (f"# The chunk with each head and step count\n\n`python bench/head_steps.py --rounds {a.rounds}` on "
            f"{cpu_label()}, torch {torch.__version__}, {torch.get_num_threads()} threads; batch 1, random weights, "
            "medians of interleaved rounds. The chunk is the encoders, the fusion and the head; under bf16 the "
            "head's loop runs in fp32 on bf16 weight copies where the CPU has native bf16 (docs/heads.md).\n\n"
            + "\n".join(lines) + "\n")
    print(text)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(text)


if __name__ == "__main__":
    main()
