"""What the stereo signal at the wrist says about the clock's distance and bearing over the last 30 cm of an approach.

The expert's path (sim/expert.py): across at its cruise height (0.21-0.27 m, here 0.24), then in depth once the
clock is in view, then down onto the tag. The microphones ride 16 cm above the tip and 8 cm either side of the
camera (sim/scene.py), so they never come closer to the clock than the camera's height above it. For each leg, the
tip stepped towards the clock (at x = 0.55, y = +0.40, on the left), the simulator's own renderer (room, late
tail, wrist shadow and table as in the env; stationary noise band-limited to 10 kHz at the clock's sound height, so
the level is defined), and per position:

- the microphones' mean distance to the clock;
- the level (dB, mean of the channels) relative to the leg's first position;
- the broadband level difference left - right (ILD, dB) and the time difference (right lags left, us);
- the clock-to-clock level spread the scenarios draw (uniform +-3 dB), against which a level change must stand out
  for the level alone to tell distance.

    python bench/audio_near_field.py --out docs/results/near-field.md

numpy and scipy only (no torch): the geometry and the renderer, nothing trained.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.signal import butter, fftconvolve, lfilter

from soundact.benchmark.floors import cpu_label
from soundact.sim import scene
from soundact.sim.acoustics import Room, Source, StereoRenderer

FS, BLOCK, BLOCKS = 48_000, 2400, 8
CLOCK = np.array([0.55, 0.40, scene.SOUND_HEIGHT])
CRUISE_Z = 0.24
LEVEL_SPREAD_DB = 6.0  # scenarios._level: uniform(-3, 3) dB between clocks


def legs() -> dict[str, list[np.ndarray]]:
    above = scene.TAG_TOP + scene.TIP_RADIUS
    d = [0.30, 0.20, 0.10, 0.05, 0.0]
    return {
        "across (lateral, cruise height)": [np.array([CLOCK[0], CLOCK[1] - s, CRUISE_Z]) for s in d],
        "in depth (cruise height)": [np.array([CLOCK[0] - s, CLOCK[1], CRUISE_Z]) for s in d],
        "down onto the tag": [np.array([CLOCK[0], CLOCK[1], above + (CRUISE_Z - above) * f])
                              for f in (1.0, 0.66, 0.33, 0.1, 0.0)],
    }


def measure(tip: np.ndarray, source: np.ndarray, room: Room) -> tuple[float, float, float, float]:
    r = StereoRenderer([Source(source, CLOCK, 1.0, "clock")], room, scene.mic_offsets(), fs=FS, block=BLOCK,
                       n_blocks=BLOCKS, mic_noise=0.0, ambient_level=0.0, table=(scene.TABLE_X, scene.TABLE_Y),
                       rng=np.random.default_rng(0))
    x = np.concatenate([r.start(tip)] + [r.step(tip) for _ in range(BLOCKS)], axis=1)[:, BLOCK:].astype(np.float64)
    level = 10 * np.log10(np.mean(x**2, axis=1))
    xc = fftconvolve(x[1], x[0][::-1])
    lag = (int(np.argmax(xc)) - (x.shape[1] - 1)) / FS * 1e6
    mics = tip + scene.mic_offsets()
    return float(np.linalg.norm(mics - CLOCK, axis=1).mean()), float(level.mean()), float(level[0] - level[1]), lag


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="write the table (markdown) here")
    args = ap.parse_args()
    room = Room.around_table(absorption=0.35)
    n = StereoRenderer.required_length(room, FS, BLOCK, BLOCKS)
    b, a = butter(6, 10_000 / (FS / 2))
    source = (lfilter(b, a, np.random.default_rng(0).standard_normal(n)) * 0.25).astype(np.float32)
    lines = [f"# The clock's sound over the last 30 cm of an approach ({cpu_label()}; numpy, no torch)", "",
             "Made by `python bench/audio_near_field.py --out docs/results/near-field.md`. The clock at "
             f"x = {CLOCK[0]}, y = +{CLOCK[1]} (left); the tip stepped towards it along each leg of the expert's "
             f"path (horizontal offset, height above the press point). Clock-to-clock level spread in the scenarios: "
             f"{LEVEL_SPREAD_DB:.0f} dB.", ""]
    for leg, tips in legs().items():
        lines += [f"## {leg}", "", "| tip from the press point (cm) | microphones to clock (cm) | level re. start (dB) | "
                  "ILD L-R (dB) | right lags left (us) |", "|---|---|---|---|---|"]
        first = None
        for tip in tips:
            dist, level, ild, lag = measure(tip, source, room)
            first = level if first is None else first
            off = 100 * (tip - np.array([CLOCK[0], CLOCK[1], scene.TAG_TOP + scene.TIP_RADIUS]))
            where = f"{np.hypot(off[0], off[1]):.0f} across, {off[2]:.0f} up"
            lines.append(f"| {where} | {100 * dist:.0f} | {level - first:+.1f} | {ild:+.1f} | {lag:+.0f} |")
        lines.append("")
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()

