"""The head's chunk on bf16 and on int8 weight copies, eager and compiled, in interleaved rounds.

For each spec (random weights: speed does not depend on them), four copies of the same head sample one chunk at
batch 1 under the precision ``auto`` picks here (bf16 autocast on a native-bf16 CPU): the bf16 copies eagerly and
compiled (``--compile``), and the int8 copies (``--head-weights int8``) eagerly (fbgemm) and compiled (oneDNN's
int8 GEMM, only on CPUs with AMX-INT8 or AVX512-VNNI). The variants take turns within each round, so a drift of
the machine's speed hits all of them alike; the table gives the medians over rounds and each variant's largest
difference from the fp32 loop's trajectory (same noise). Prints a markdown table and writes it to --out.

    python bench/compiled_int8.py --out bench/compiled_int8.md
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compiled_head import SPECS, _head, _spec  # noqa: E402  (a sibling script: the same specs and heads)
from soundact.benchmark.floors import cpu_label, timed  # noqa: E402
from soundact.benchmark.policy_bench import autocast_for, precisions_to_run  # noqa: E402
from soundact.precision import native_int8_gemm  # noqa: E402


def variants(label: str, precision: str) -> tuple[dict, torch.Tensor, torch.Tensor]:
    """The heads to time, the conditioning, and the fp32 loop's trajectory they are compared with."""
    head = _head(label)
    cond = torch.randn(1, head.cond_dim, generator=torch.Generator().manual_seed(1))
    reference = head.sample(cond, generator=torch.Generator().manual_seed(0))  # fp32, no copies
    heads = {}
    for weights, compiled in (("auto", False), ("auto", True), ("int8", False), ("int8", True)):
        if weights == "int8" and compiled and not native_int8_gemm()[0]:
            continue
        h = copy.deepcopy(head)
        h.cpu_weights = weights
        if compiled:
            with autocast_for(precision):
                h.compile_denoiser()
        name = ("compiled" if compiled else "eager") + (", int8 copies" if weights == "int8" else ", bf16 copies")
        heads[name] = h
    return heads, cond, reference


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="bench/compiled_int8.md")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=5, help="chunks per variant and round (their median is kept)")
    ap.add_argument("--specs", nargs="+", default=["lerobot_dp_equivalent", "ours (paper size)", "ours@cpu"],
                    choices=list(SPECS))
    a = ap.parse_args()
    t0 = time.time()
    lines = [
        "# The head on bf16 and int8 weight copies, eager and compiled",
        "",
        f"`python bench/compiled_int8.py {' '.join(sys.argv[1:])}` on {cpu_label()}, {torch.get_num_threads()} "
        f"threads, torch {torch.__version__}, {time.strftime('%Y-%m-%d')}, alone on the machine. Head chunk at batch 1 "
        f"(all denoising steps of the spec's sampler), medians over {a.rounds} interleaved rounds of {a.repeats} "
        f"chunks each. int8 compiled: {native_int8_gemm()[1]}.",
        "",
        "| spec | precision | variant | ms / chunk | range over rounds | x compiled bf16 | max abs diff from fp32 |",
        "| --- | --- | --- | ---: | --- | ---: | ---: |",
    ]
    for label in a.specs:
        precision = precisions_to_run(_spec(label))[0]
        print(f"{label}: building and compiling the variants ...", file=sys.stderr)
        heads, cond, reference = variants(label, precision)
        times: dict[str, list[float]] = {name: [] for name in heads}
        diffs = {}
        with torch.no_grad(), autocast_for(precision):
            for name, h in heads.items():
                out = h.sample(cond, generator=torch.Generator().manual_seed(0))
                diffs[name] = float((out - reference).abs().max())
            for r in range(a.rounds):
                print(f"{label}: round {r + 1} of {a.rounds}", file=sys.stderr)
                for name, h in heads.items():
                    times[name].append(1e3 * statistics.median(timed(lambda h=h, c=cond: h.sample(c), a.repeats)))
        base = statistics.median(times["compiled, bf16 copies"])
        for name in heads:
            ms = statistics.median(times[name])
            lines.append(f"| {label} | {precision} | {name} | {ms:.1f} | {min(times[name]):.1f} - "
                         f"{max(times[name]):.1f} | {ms / base:.2f} | {diffs[name]:.1e} |")
            print(lines[-1], flush=True)
    lines.append("")
    lines.append(f"{time.time() - t0:.0f} s in all, compilation included.")
    Path(a.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
