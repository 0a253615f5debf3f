"""A trained policy's action chunk on a GPU at batch 1, loaded as `soundact eval` and the runner load it.

    python bench/gpu/chunk_latency.py RUN_FOLDER --device cuda --out chunk.json [--compile]

Where RUN_FOLDER holds no trained model (training stopped before its first checkpoint), a freshly initialised
paper-size `ours` is timed instead and the JSON says so: speed does not depend on the weights. The observation is
random data of the spec's shapes. Each time waits for the GPU's queued kernels. `--compile` also times the
compiled denoising step (`soundact eval --compile`); `soundact bench --device cuda` has compiled rows too.
Prints one JSON object and writes it to --out.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from soundact.benchmark.floors import synchronizer, timed
from soundact.benchmark.policy_bench import autocast_for, fitted_policy, random_batch
from soundact.checkpoint import MODEL_FILE, load_policy
from soundact.precision import inference_precision
from soundact.specs import load_spec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", help="a run folder or policy file written by soundact train")
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--compile", action="store_true", help="also time the compiled denoising step")
    ap.add_argument("--out", help="also write the JSON here")
    a = ap.parse_args()
    device = torch.device(a.device)
    run = Path(a.run)
    trained = run.is_file() or (run / MODEL_FILE).is_file()
    policy = load_policy(run, device) if trained else fitted_policy(load_spec("ours"), device).eval()
    choice = inference_precision(policy.spec.training.precision, device)
    obs = random_batch(policy.spec, 1, device=device)

    def chunk() -> torch.Tensor:
        with torch.no_grad(), autocast_for(choice.precision, device):
            return policy.predict_action_chunk(obs)

    eager = timed(chunk, a.repeats, warmup=3, device=device)
    result = {
        "device": str(device),
        "name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "torch": torch.__version__,
        "spec": policy.spec.name,
        "weights": "trained" if trained else f"random (no {MODEL_FILE} in {run})",
        "precision": choice.precision,
        "chunk_shape": list(chunk().shape),
        "eager_ms_median": round(1e3 * statistics.median(eager), 2),
        "eager_ms": [round(1e3 * t, 2) for t in eager],
    }
    if a.compile:
        start = time.perf_counter()
        policy.compile_for_inference(device, choice.precision)
        synchronizer(device)()
        compiled = timed(chunk, a.repeats, warmup=3, device=device)
        result.update({
            "compiled": bool(getattr(policy.head, "is_compiled", False)),
            "compile_s": round(time.perf_counter() - start, 1),
            "compiled_ms_median": round(1e3 * statistics.median(compiled), 2),
            "compiled_ms": [round(1e3 * t, 2) for t in compiled],
        })
    text = json.dumps(result, indent=2)
    print(text)
    if a.out:
        with open(a.out, "w") as fh:
            fh.write(text + "\n")


if __name__ == "__main__":
    main()
