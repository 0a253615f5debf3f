"""``soundact sim bench``: environment steps per second, by component, against real time (20 steps/s).

Every configuration runs the same scripted sweep in one process, one after the other, so the numbers are ratios
measured side by side on one machine, not absolute claims.
"""

from __future__ import annotations

import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from .env import CONTROL_RATE, MAX_EPISODE_STEPS, RingOffEnv

# (label, env keyword arguments, setting)
CONFIGS = [
    ("physics only (no image, no audio)", dict(render_image=False, compute_audio=False), "in_distribution"),
    ("audio only (clock)", dict(render_image=False), "in_distribution"),
    ("image 224 px only", dict(compute_audio=False), "in_distribution"),
    ("full, 96 px (clock)", dict(image_size=96), "in_distribution"),
    ("full, 224 px (clock)", dict(), "in_distribution"),
    ("full, 224 px (clock + distractor)", dict(), "unseen_distractors"),
    ("full, 224 px, no reverb tail", dict(reverb=False), "in_distribution"),
]


def _sweep_action(k: int) -> np.ndarray:
    """Back and forth across the table at full speed: every step moves (audio geometry changes every block)."""
    direction = 1.0 if (k // 30) % 2 == 0 else -1.0
    return np.array([0.0, 0.02 * direction, 0.0], dtype=np.float32)


def measure(kwargs: dict, setting: str, steps: int, resets: int) -> dict:
    env = RingOffEnv(setting=setting, **kwargs)
    env.reset(seed=0)
    env.step(_sweep_action(0))  # warm up: the GL context and the first frame
    t0 = time.perf_counter()
    for r in range(resets):
        env.reset(seed=r + 1)
    t_reset = (time.perf_counter() - t0) / resets
    env.reset(seed=123)
    done_steps, t_step = 0, 0.0
    while done_steps < steps:
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(_sweep_action(done_steps))
        t_step += time.perf_counter() - t0
        done_steps += 1
        if term or trunc:
            env.reset(seed=1000 + done_steps)
    env.close()
    sps = done_steps / t_step
    episode = MAX_EPISODE_STEPS / (MAX_EPISODE_STEPS / sps + t_reset)
    return {"steps_per_s": sps, "reset_ms": 1000 * t_reset, "episode_steps_per_s": episode}


def run(steps: int = 200, resets: int = 3, repeats: int = 3, configs=CONFIGS, log=print) -> list[dict]:
    """Round-robin over the configurations ``repeats`` times (so a burst of load hits all alike); medians."""
    runs: dict[str, list[dict]] = {label: [] for label, _, _ in configs}
    for rep in range(repeats):
        for label, kwargs, setting in configs:
            r = measure(kwargs, setting, steps, resets)
            runs[label].append(r)
            log(f"[{rep + 1}/{repeats}] {label:40s} {r['steps_per_s']:8.1f} steps/s   reset {r['reset_ms']:6.1f} ms")
    rows = []
    for label, rs in runs.items():
        sps = [r["steps_per_s"] for r in rs]
        row: dict[str, Any] = {k: float(np.median([r[k] for r in rs])) for k in rs[0]}
        row.update(label=label, min=min(sps), max=max(sps), repeats=len(rs))
        rows.append(row)
    return rows


def table(rows: list[dict], steps: int) -> str:
    lines = [
        "| configuration | steps/s (median) | range over repeats | x real time (20/s) | reset (ms) | steps/s over a 280-step episode incl. reset |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r['label']} | {r['steps_per_s']:.0f} | {r['min']:.0f}-{r['max']:.0f} | "
            f"{r['steps_per_s'] / CONTROL_RATE:.1f} | {r['reset_ms']:.0f} | {r['episode_steps_per_s']:.0f} |"
        )
    return "\n".join(lines)


def write_report(rows: list[dict], steps: int, out_md: Path, out_png: Path | None) -> None:
    import os

    head = (
        "# Simulator speed\n\n"
        "Written by `soundact sim bench`. Each row runs "
        f"{steps} steps ({rows[0]['repeats']} repeats, round-robin over the rows, median reported) "
        "of the same back-and-forth sweep (every step moves the arm, so the audio geometry changes "
        "every block); reset is timed separately and averaged. All rows ran one after another in one process, so "
        "compare them with each other, not with other machines.\n\n"
        f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores visible, Python {platform.python_version()}, "
        f"MUJOCO_GL={os.environ.get('MUJOCO_GL', '(unset)')}, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '(unset)')}.\n\n"
    )
    out_md.parent.mkdir(parents=True, exist_ok=True)
    out_md.write_text(head + table(rows, steps) + "\n")
    if out_png is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(8, 3.6))
        labels = [r["label"] for r in rows]
        vals = [r["steps_per_s"] for r in rows]
        ax.barh(labels, vals, color="#4a7fb5")
        ax.axvline(CONTROL_RATE, color="crimson", ls="--", label="real time (20 steps/s)")
        ax.set_xscale("log")
        ax.set_xlabel("environment steps per second (log scale)")
        ax.invert_yaxis()
        ax.legend(loc="lower right")
        for y, v in enumerate(vals):
            ax.text(v, y, f" {v:.0f}", va="center", fontsize=8)
        fig.tight_layout()
        out_png.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out_png, dpi=110)
        plt.close(fig)
