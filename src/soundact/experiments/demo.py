"""``soundact demo``: the whole path on the embedded default, the simulated ring-off task.

Collect expert demonstrations -> train the CPU profile of the paper's policy -> evaluate it in distribution
-> print SR / PSR. Every stage resumes: rerunning after an interruption continues where it stopped.
``quick`` runs the same path with a few episodes and steps (for the test suite), with no success target.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from ..checkpoint import load_policy
from ..specs import BUILTIN_SPECS, load_spec
from ..train.trainer import train, training_device
from .evaluate import evaluate


@dataclass(frozen=True)
class DemoPlan:
    episodes: int
    image_size: int
    max_steps: int | None
    epochs: int
    eval_episodes: int | None
    overlays: tuple[str, ...]  # after the CPU profile


FULL = DemoPlan(episodes=80, image_size=64, max_steps=None, epochs=9, eval_episodes=None, overlays=())
# same path, toy sizes (the shipped tiny profile, the test suite's model): a minute or two on two cores
QUICK = DemoPlan(episodes=4, image_size=32, max_steps=6, epochs=1, eval_episodes=2, overlays=("tiny",))


def run_demo(out: str | Path = "runs/demo", *, quick: bool = False, specs_dir: str | Path = BUILTIN_SPECS,
             device: str | None = None, progress: bool = True, head: str | None = None) -> dict:
    """``head`` swaps the action head by registered name (``mlp``: a regression head, for comparison)."""
    from ..sim.collect import collect

    plan = QUICK if quick else FULL
    out = Path(out)
    specs_dir = Path(specs_dir)
    spec_file, profile_file = specs_dir / "ours.yaml", specs_dir / "profiles" / "cpu.yaml"
    for f in (spec_file, profile_file):
        if not f.is_file():
            raise FileNotFoundError(f"{f} not found: --specs must be a folder holding ours.yaml and profiles/cpu.yaml")
    timings = {}
    t0 = time.time()
    data = out / "demos.zarr"
    collect(data, plan.episodes, image_size=plan.image_size, seed=0, progress=progress)
    timings["collect_s"] = time.time() - t0

    swap = [{"name_suffix": f"+{head}", "head": {"name": head, "params": {}}}] if head is not None else []
    spec = load_spec(spec_file, profile_file, *plan.overlays, *swap, f"training.epochs={plan.epochs}")
    device = str(training_device(device, local_rank=0, distributed=False))  # evaluated where it trained
    t1 = time.time()
    train(spec, data, out / "policy", device=device, max_steps=plan.max_steps, progress=progress)
    timings["train_s"] = time.time() - t1

    t2 = time.time()
    policy = load_policy(out / "policy", device=device)
    report = evaluate(policy, "in_distribution", image_size=plan.image_size, max_episodes=plan.eval_episodes,
                      device=device, progress=progress)
    timings["eval_s"] = time.time() - t2
    result = {"spec": spec.name, "episodes": plan.episodes, "sr": report.sr, "psr": report.psr,
              "eval_episodes": len(report.episodes), **{k: round(v, 1) for k, v in timings.items()},
              "total_s": round(time.time() - t0, 1),
              # per episode, so a miss can be looked at (soundact eval --video replays one)
              "outcomes": report.to_json()["episodes"]}
    (out / "demo.json").write_text(json.dumps(result, indent=2))
    return result
