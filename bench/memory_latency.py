"""What an audio memory costs at run time, against ``ours@cpu`` without one, measured side by side.

For each spec (``ours@cpu``, ``ours+bearing_latch@cpu``, ``ours+gru@cpu``; random weights, a fitted normaliser)
this times, in interleaved rounds on one thread pool: the chunk (``predict_chunk``: the encoders, the memory's
token, the fusion and the head) and the memory's steps for the 8 control steps a chunk serves (each: a 64 ms
frame's features and one state update), two ways in turn: one at a time at every observation (the runner's former way)
and queued, then run together when the state is read (the runner now). The cost per chunk is the chunk
plus its 8 steps. The table (medians, and the ratios to ``ours@cpu``) is printed and written to
docs/results/memory-latency.md with the CPU.

    python bench/memory_latency.py [--rounds 5] [--chunks 20]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from soundact.benchmark.floors import cpu_label
from soundact.memory.base import AudioMemory
from soundact.policy import SoundActPolicy
from soundact.runtime import PolicyRunner
from soundact.specs import load_spec

OUT = Path(__file__).resolve().parents[1] / "docs" / "results" / "memory-latency.md"
SPECS = {"ours@cpu": "ours", "ours+bearing_latch@cpu": "memory/ours+bearing_latch",
         "ours+gru@cpu": "memory/ours+gru"}
ROOT = Path(__file__).resolve().parents[1]


def runner_for(path: str) -> PolicyRunner:
    spec = load_spec(ROOT / "specs" / f"{path}.yaml", "cpu")
    torch.manual_seed(0)
    policy = SoundActPolicy(spec)
    policy.normalizer.fit({"state": torch.randn(64, 4), "action": 0.01 * torch.randn(64, 3)})
    return PolicyRunner(policy.eval(), audio_rate=48000)


def observation(rng: np.random.Generator, size: int) -> dict:
    return {"image": rng.integers(0, 255, (size, size, 3), dtype=np.uint8),
            "state": np.array([0.42, 0.0, 0.25, 0.0], np.float32),
            "audio": (0.05 * rng.standard_normal((2, 2400))).astype(np.float32)}


STEPS = 8  # control steps a chunk serves (the cpu profile's n_action_steps)


def step_by_step(r: PolicyRunner, check) -> float:
    """Seconds for STEPS memory steps run at every observation: the newest frame resampled, its features, one step."""
    memory = r.memory
    assert memory is not None
    state = r.memory_state
    t0 = time.perf_counter()
    for _ in range(STEPS):
        r.audio.append(check.audio)
        frame = r.audio.latest(memory.frame)[None, :2]
        pose = torch.from_numpy(check.state[None, :3])
        state = memory.step(state, memory.step_features(frame), pose)
    return time.perf_counter() - t0


def queued_steps(r: PolicyRunner, check) -> float:
    """Seconds for STEPS memory steps queued and then run together, as the runner does (the state read once)."""
    r._flush_memory()  # nothing left queued from before
    t0 = time.perf_counter()
    for _ in range(STEPS):
        r._make_room_for(check.audio.shape[1])
        r.audio.append(check.audio)
        r._queue_memory_step(check.state)
    r._flush_memory()
    return time.perf_counter() - t0


def training_scan_table(runners: dict[str, PolicyRunner], rounds: int) -> list[str]:
    """Training unrolls each window's memory over its history: the latch's closed-form scan against the same
    update taken step by step (the base class's scan), on a batch of 32 windows of 200 steps, in turn."""
    lines = ["", "Training's unroll over each window's history (32 windows x 200 steps of features; medians of "
             f"{rounds * 10} calls each, taken in turn; the two agree to fp32 rounding, a test checks):", "",
             "| spec | step by step (ms) | closed form (ms) | speed-up |", "|---|---|---|---|"]
    gen = torch.Generator().manual_seed(0)
    for name, r in runners.items():
        memory = r.memory
        if memory is None or type(memory).scan is AudioMemory.scan:
            continue
        feats = torch.randn(32, 200, memory.n_features, generator=gen)
        feats[..., 0] = torch.where(torch.rand(32, 200, generator=gen) < 0.3, -0.3, -1.5)
        poses, mask = torch.randn(32, 200, 3, generator=gen), torch.ones(32, 200, dtype=torch.bool)
        times: dict[str, list[float]] = {"step": [], "closed": []}
        with torch.inference_mode():
            for _ in range(rounds * 10):
                for way, scan in (("step", AudioMemory.scan), ("closed", type(memory).scan)):
                    t0 = time.perf_counter()
                    scan(memory, feats, poses, mask)
                    times[way].append(time.perf_counter() - t0)
        one, closed = statistics.median(times["step"]), statistics.median(times["closed"])
        lines.append(f"| {name} | {one * 1e3:.2f} | {closed * 1e3:.2f} | {one / closed:.1f}x |")
        print(lines[-1], flush=True)
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--chunks", type=int, default=20, help="chunks (and their 8 memory steps) timed per spec and round")
    a = ap.parse_args()
    runners = {name: runner_for(path) for name, path in SPECS.items()}
    rng = np.random.default_rng(0)
    chunk: dict[str, list[float]] = {n: [] for n in runners}
    stepwise: dict[str, list[float]] = {n: [] for n in runners}
    queued: dict[str, list[float]] = {n: [] for n in runners}
    for r in runners.values():  # warm-up: fill the histories and the buffers, one chunk each
        for _ in range(3):
            r._push(observation(rng, r.obs_spec.image_size), None)
        r.predict_chunk()
    with torch.inference_mode():
        for _ in range(a.rounds * a.chunks):
            for name, r in runners.items():  # chunk by chunk in turn: the machine's drift hits every spec alike
                obs = observation(rng, r.obs_spec.image_size)
                t0 = time.perf_counter()
                r.predict_chunk()
                chunk[name].append(time.perf_counter() - t0)
                if r.memory is not None:
                    check = r.check_observation(obs)
                    stepwise[name].append(step_by_step(r, check))
                    queued[name].append(queued_steps(r, check))
    base = statistics.median(chunk["ours@cpu"])
    lines = [
        "# Audio memory: run-time cost against ours@cpu",
        "",
        f"`python bench/memory_latency.py --rounds {a.rounds} --chunks {a.chunks}`, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads; CPU: {cpu_label()}. Medians of {a.rounds * a.chunks} chunks each, the "
        f"specs (and the two ways of running the memory) taken in turn, chunk by chunk. A chunk serves {STEPS} control steps, so a memory's cost per "
        f"chunk is its chunk plus what its {STEPS} steps cost: one at a time at every observation (how the runner "
        "ran it before 2026-12-25), or queued and run together when the chunk is requested (the runner now).",
        "",
        f"| spec | chunk (ms) | {STEPS} steps one by one (ms) | {STEPS} steps queued (ms) | per chunk, one by one "
        "| per chunk, queued |",
        "|---|---|---|---|---|---|",
    ]
    for name in runners:
        c = statistics.median(chunk[name])
        one = statistics.median(stepwise[name]) if stepwise[name] else 0.0
        many = statistics.median(queued[name]) if queued[name] else 0.0
        lines.append(f"| {name} | {c * 1e3:.2f} | {one * 1e3:.2f} | {many * 1e3:.2f} | "
                     f"{(c + one) / base:.3f}x | {(c + many) / base:.3f}x |")
        print(lines[-1], flush=True)
    lines += training_scan_table(runners, a.rounds)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
