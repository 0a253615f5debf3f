"""The opt-in compiled denoising step (``soundact eval/run --compile``) against the eager one, side by side.

For each spec and precision (random weights: speed does not depend on them), in one process and one after the other:
the head's chunk (all denoising steps) at batch 1 eagerly, then compiled, medians of --repeats after a warm-up, with
the largest difference between the two trajectories. Under bf16 (CPU autocast, as `precision: auto` gives on a CPU
with native bf16) both paths run the large convolutions on their bf16 weight copies; the compiled graph takes them
as inputs. The compilation time is measured twice, each in a fresh
subprocess run one after the other: with an empty inductor cache (the first start on a machine) and with the cache
the first left behind (every later start). Prints a markdown table and writes it to --out.

    python bench/compiled_head.py --out bench/compiled_head.md
    python bench/compiled_head.py --precisions fp32 bf16 --specs lerobot_dp_equivalent "ours (paper size)"
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SPECS = {"ours@cpu": ("ours", "cpu"), "lerobot_dp_equivalent": None, "ours (paper size)": ("ours",)}


def _spec(label: str):
    from soundact.benchmark.report import LEROBOT_EQUIVALENT
    from soundact.specs import load_spec, resolve_spec

    args = SPECS[label]
    return resolve_spec(LEROBOT_EQUIVALENT, "lerobot_dp_equivalent") if args is None else load_spec(*args)


def _head(label: str):
    import torch

    from soundact.policy import SoundActPolicy

    torch.manual_seed(0)
    policy = SoundActPolicy(_spec(label)).eval()
    return policy.head


def _precision(precision: str):
    import torch

    return torch.autocast("cpu", dtype=torch.bfloat16) if precision == "bf16" else contextlib.nullcontext()


def worker(label: str, precision: str) -> dict:
    """Compile one spec's head in this (fresh) process: seconds to the first compiled chunk."""
    import torch

    head = _head(label)
    torch.manual_seed(0)
    with _precision(precision):
        seconds = head.compile_denoiser()
    return {"compile_s": seconds, "compiled": head.is_compiled}


def side_by_side(label: str, repeats: int, precision: str) -> dict:
    with _precision(precision):
        return _side_by_side(label, repeats, precision)


def _side_by_side(label: str, repeats: int, precision: str) -> dict:
    import torch

    from soundact.benchmark.floors import median, timed

    head = _head(label)
    cond = torch.randn(1, head.cond_dim, generator=torch.Generator().manual_seed(1))
    steps = head.params.num_inference_steps

    def chunk():
        return head.sample(cond, generator=torch.Generator().manual_seed(0))

    eager_out = chunk()
    eager_ms = 1e3 * median(timed(chunk, repeats))
    compile_s = head.compile_denoiser()
    compiled_out = chunk()
    compiled_ms = 1e3 * median(timed(chunk, repeats))
    eager_again_ms = 1e3 * median(timed(lambda: _eager(head, cond), repeats))
    return {"spec": label, "precision": precision, "steps": steps, "eager_ms": eager_ms, "compiled_ms": compiled_ms,
            "eager_again_ms": eager_again_ms, "compile_s_in_process": compile_s, "compiled": head.is_compiled,
            "max_abs_diff": float((compiled_out - eager_out).abs().max())}


def _eager(head, cond):
    """The eager path again after the compiled one (so a drift of the machine's speed shows in the table)."""
    import torch

    saved, head._compiled_step = head._compiled_step, None
    try:
        return head.sample(cond, generator=torch.Generator().manual_seed(0))
    finally:
        head._compiled_step = saved


def compile_cost(label: str, precision: str) -> tuple[float, float]:
    """(cold, warm) seconds: a fresh process with an empty inductor cache, then one more with that cache."""
    out = []
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache}
        for _ in range(2):
            res = subprocess.run([sys.executable, __file__, "--worker", label, "--precisions", precision], env=env, capture_output=True,
                                 text=True, check=True)
            out.append(json.loads(res.stdout.strip().splitlines()[-1])["compile_s"])
    return out[0], out[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="bench/compiled_head.md")
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--specs", nargs="+", default=list(SPECS), choices=list(SPECS))
    ap.add_argument("--precisions", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16"],
                    help="bf16: CPU autocast, the bf16 weight copies where the CPU has native bf16")
    ap.add_argument("--skip-compile-cost", action="store_true",
                    help="leave out the cold/warm compile times (two fresh processes per row)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        print(json.dumps(worker(a.worker, a.precisions[0])))
        return
    import torch

    from soundact.benchmark.floors import cpu_label

    t0 = time.time()
    rows = []
    for label in a.specs:
        for precision in a.precisions:
            print(f"{label}, {precision}: eager, compiled ...", file=sys.stderr)
            r = side_by_side(label, a.repeats, precision)
            r["cold_s"] = r["warm_s"] = float("nan")
            if not a.skip_compile_cost:
                print(f"{label}, {precision}: compile cost in fresh processes (cold, then warm cache) ...",
                      file=sys.stderr)
                r["cold_s"], r["warm_s"] = compile_cost(label, precision)
            rows.append(r)
    lines = [
        "# The compiled denoising step against the eager one",
        "",
        f"`python bench/compiled_head.py {' '.join(sys.argv[1:])}` on {cpu_label()}, "
        f"{torch.get_num_threads()} threads, torch {torch.__version__}, {time.strftime('%Y-%m-%d')}, "
        f"{time.time() - t0:.0f} s, alone on the machine. Head chunk at batch 1 (all denoising steps of the spec's "
        f"sampler), medians of {a.repeats}; eager measured before and after the compiled one in the same process. "
        "bf16: CPU autocast, the large convolutions on their bf16 weight copies (eager and compiled alike).",
        "",
        "| spec | precision | steps | eager ms / chunk | compiled ms / chunk | speed-up | eager again | max abs diff | "
        "compile, cold cache | compile, warm cache |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        ok = "" if r["compiled"] else " (fell back to eager)"
        lines.append(f"| {r['spec']} | {r['precision']} | {r['steps']} | {r['eager_ms']:.1f} | {r['compiled_ms']:.1f}{ok} | "
                     f"{r['eager_ms'] / r['compiled_ms']:.2f}x | {r['eager_again_ms']:.1f} | {r['max_abs_diff']:.1e} | "
                     f"{r['cold_s']:.0f} s | {r['warm_s']:.0f} s |")
    text = "\n".join(lines) + "\n"
    print(text)
    Path(a.out).write_text(text)


if __name__ == "__main__":
    main()
