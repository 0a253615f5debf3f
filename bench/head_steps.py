"""The chunk at batch 1 with each head at each step count, side by side: DDIM 16 (the paper's sampler), DPM-Solver++ 4,
and the flow head in 1, 2 and 4 Euler steps, for the paper-size spec and the CPU profile.

Random weights and a fitted normaliser (speed does not depend on training); the whole chunk
(``predict_action_chunk``: the encoders, the fusion and the head) and the head alone, timed in interleaved rounds
(each variant once per round, so drift hits them alike); medians. fp32, and bf16 where this CPU runs it natively.
Prints the table (with each row's ratio to DDIM 16 of the same spec and precision) and writes it to --out with the
CPU.

    python bench/head_steps.py [--rounds 5] [--out docs/results/head-steps.md]
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from pathlib import Path

import torch

from soundact.benchmark.floors import cpu_label
from soundact.benchmark.policy_bench import fitted_policy, random_batch
from soundact.precision import native_bf16
from soundact.specs import load_spec

VARIANTS = [("ours", "ddim", 16), ("ours", "dpm_solver", 4), ("ours_flow", "flow", 1), ("ours_flow", "flow", 2),
            ("ours_flow", "flow", 4)]
OUT = Path(__file__).resolve().parents[1] / "docs" / "results" / "head-steps.md"


def build(name: str, profile: list[str], sampler: str, steps: int):
    overlay: dict = {"head": {"params": {"num_inference_steps": steps}}}
    if sampler != "flow":
        overlay["head"]["params"]["scheduler"] = sampler
    spec = load_spec(name, *profile, overlay)
    policy = fitted_policy(spec).eval()
    return policy, random_batch(spec, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", default=str(OUT))
    a = ap.parse_args()
    precisions = ["fp32"] + (["bf16"] if native_bf16("cpu")[0] else [])
    lines = ["| spec | precision | head | steps | chunk ms | head ms | chunk vs DDIM 16 | head vs DDIM 16 |",
             "|---|---|---|---:|---:|---:|---:|---:|"]
    for size, profile in (("paper size", []), ("CPU profile", ["cpu"])):
        built = {v: build(v[0], profile, v[1], v[2]) for v in VARIANTS}
        for precision in precisions:
            ctx = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if precision == "bf16" \
                else contextlib.nullcontext
            chunk: dict = {v: [] for v in VARIANTS}
            head: dict = {v: [] for v in VARIANTS}
            with torch.no_grad():
                for policy, obs in built.values():  # warm-up
                    with ctx():
                        policy.predict_action_chunk(obs)
                for _ in range(a.rounds):
                    for v, (policy, obs) in built.items():
                        with ctx():
                            t = time.perf_counter()
                            cond = policy.encode(obs)
                            t_head = time.perf_counter()
                            policy.head.sample(cond)
                            end = time.perf_counter()
                        chunk[v].append(end - t)
                        head[v].append(end - t_head)
            base_c, base_h = statistics.median(chunk[VARIANTS[0]]), statistics.median(head[VARIANTS[0]])
            for v in VARIANTS:
                c, h = statistics.median(chunk[v]), statistics.median(head[v])
                lines.append(f"| {v[0]} ({size}) | {precision} | {v[1]} | {v[2]} | {1e3 * c:.1f} | {1e3 * h:.1f} | "
                             f"{base_c / c:.2f}x | {base_h / h:.2f}x |")
                print(lines[-1], flush=True)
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
