"""Train ``specs/ours.yaml`` + the CPU profile + an overlay for N steps, then evaluate in distribution.

The exploratory runs behind docs/results.md ("what the diffusion head needs on a CPU budget"):

    python bench/probe_config.py NAME '{"head": {"name": "mlp", "params": {}}}' 800 --data runs/demo/demos.zarr

The overlay is a profile (JSON; the syntax of docs/specs.md) applied after the CPU profile; results print as one line.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from soundact.checkpoint import load_policy
from soundact.experiments.evaluate import evaluate
from soundact.specs import load_spec
from soundact.train.trainer import train

ROOT = Path(__file__).resolve().parents[1]


def probe_parser(doc: str) -> argparse.ArgumentParser:
    """The arguments every probe takes: a run name, a JSON overlay, a step budget and the dataset."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("name")
    ap.add_argument("overlay", help="JSON profile applied after specs/profiles/cpu.yaml")
    ap.add_argument("steps", type=int)
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", default="runs/probe")
    return ap


def train_probe(a: argparse.Namespace):
    """Train ours + the CPU profile + the overlay for ``a.steps`` (a finished run resumes at no cost)."""
    spec = load_spec(ROOT / "specs/ours.yaml", ROOT / "specs/profiles/cpu.yaml", json.loads(a.overlay))
    run = Path(a.out) / a.name
    return train(spec, a.data, run, max_steps=a.steps, progress=False), load_policy(run)


def main() -> None:
    a = probe_parser(__doc__).parse_args()
    result, policy = train_probe(a)
    report = evaluate(policy, "in_distribution", image_size=64, progress=False)
    print(f"{a.name}: {result.steps} steps, loss {result.final_loss:.4f}, {result.seconds:.0f} s; "
          f"SR {report.sr:.2f} PSR {report.psr:.2f}; episode steps {[e.steps for e in report.episodes]}")


if __name__ == "__main__":
    main()
