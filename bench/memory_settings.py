"""The memory settings' timeline: how long the policy must bridge silence, measured with the scripted expert.

A memory setting only tests memory if, in every episode, the silence between the clock's last sound and the clock
entering the wrist camera's view is longer than the policy's audio window (2 s for every shipped spec). This runs
the privileged scripted expert on each memory setting's ten fixed episodes plus fresh draws (seeds from 600000 on,
sides alternating) and prints, per setting: the expert's SR, the hold (how long the arm waits), and the silence
before the clock is in view (min / median / max), with the share of episodes whose silence exceeds the window.
The table is written to docs/results/memory-settings.md.

    python bench/memory_settings.py [--fresh 40]

A policy's own path differs from the expert's (so does its interval: the evaluation reports record each
episode's ``sound_end_step`` and ``first_in_view_step``); the expert's path says what the setting demands.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from soundact.benchmark.floors import cpu_model
from soundact.settings import HOLD_SILENCE_S, MEMORY_SETTINGS
from soundact.sim import RingOffEnv
from soundact.sim.env import CONTROL_RATE
from soundact.sim.expert import ScriptedExpert
from soundact.sim.scenarios import sample_scenario, scenario_set

WINDOW_S = 2.0
OUT = Path(__file__).resolve().parents[1] / "docs" / "results" / "memory-settings.md"


def timeline(setting: str, scenarios: list) -> list[dict]:
    env = RingOffEnv(setting=setting, image_size=64, render_image=False, compute_audio=False)
    expert = ScriptedExpert()
    rows = []
    try:
        for sc in scenarios:
            obs, info = env.reset(seed=sc.seed, options={"scenario": sc})
            expert.reset(sc.seed)
            in_view = 0 if info["clock_in_view"] else None
            steps, done = 0, False
            while not done:
                obs, _, terminated, truncated, info = env.step(expert.act(env))
                steps += 1
                done = terminated or truncated
                if in_view is None and info["clock_in_view"]:
                    in_view = steps
            end = env.sound_end_step
            rows.append({"success": bool(info["success"]), "hold_s": env.hold_steps / CONTROL_RATE,
                         "silence_s": None if in_view is None or end is None else (in_view - end) / CONTROL_RATE})
    finally:
        env.close()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fresh", type=int, default=40, help="fresh episodes per setting besides the fixed ten")
    a = ap.parse_args()
    lines = [
        "# The memory settings' timeline (scripted expert)",
        "",
        f"`python bench/memory_settings.py --fresh {a.fresh}`, run on {cpu_model()} (the timeline is geometry and "
        "seeds: it does not depend on the CPU). Per setting: the ten fixed episodes plus "
        f"{a.fresh} fresh ones. Silence: from the last step with the clock's direct sound to the first step with "
        f"the clock in the camera's view, on the expert's path. The arm is held until the clock has been silent "
        f"{HOLD_SILENCE_S} s.",
        "",
        "| setting | episodes | expert SR | hold (s), median | silence before view (s): min / median / max "
        f"| silence > {WINDOW_S:g} s window |",
        "|---|---|---|---|---|---|",
    ]
    for setting in MEMORY_SETTINGS:
        fresh = [sample_scenario(setting, 600_000 + i, side=("left", "right")[i % 2]) for i in range(a.fresh)]
        rows = timeline(setting, scenario_set(setting) + fresh)
        silence = np.array([r["silence_s"] for r in rows if r["silence_s"] is not None])
        sr = np.mean([r["success"] for r in rows])
        over = float(np.mean(silence > WINDOW_S)) if len(silence) else float("nan")
        lines.append(
            f"| {setting} | {len(rows)} | {sr:.2f} | {np.median([r['hold_s'] for r in rows]):.2f} | "
            f"{silence.min():.2f} / {np.median(silence):.2f} / {silence.max():.2f} | "
            f"{over:.0%} ({len(silence)} with the clock seen) |"
        )
        print(lines[-1], flush=True)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
