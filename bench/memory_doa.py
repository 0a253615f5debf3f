"""What the two microphones can tell of the clock's direction while the arm is held: the latch against physics.

In the memory settings the arm is held while the clock sounds, so everything a memory can learn of the clock's
direction is heard from one place. A pair of microphones along the world y axis measures, at best, the angle
between that axis and the ray to the source (the time difference of arrival): a cone, with no distance and no
front/back. This bench plays each setting's held start (the ten fixed episodes plus fresh draws, seeds from 700000
on, no images rendered), runs `bearing_latch` over it with the features training uses, and compares its latched
cues at the release with that truth, the cosine of the angle (`oracle_latch`'s `cue: lateral`).

Per setting it prints:
- the side told right by the latched level difference (ILD) and by the GCC-PHAT delay;
- the error of a read-out of the cosine from the latched cues: its sign from the ILD, its magnitude a line
  through the ILD's and the delay's magnitudes (5-fold cross-validated over all settings' episodes), against a
  read-out with the same sign and the mean magnitude, which knows the side and nothing finer (its error, where
  the side is right, is the true cosine's spread within a side: what is left to know once the side is known).

A read-out error near the side-only one says the latch tells the side and nothing finer. The table goes to
docs/results/memory-doa.md with the CPU's name.

    python bench/memory_doa.py [--fresh 40]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
import torchaudio

from soundact.benchmark.floors import cpu_label
from soundact.memory.bearing_latch import BearingLatchMemory
from soundact.memory.params import BearingLatchParams
from soundact.settings import MEMORY_SETTINGS
from soundact.sim import scene
from soundact.sim.env import record_held_start
from soundact.sim.scenarios import sample_scenario, scenario_set
from soundact.sim.sounds import FS

RATE = 16_000  # the shipped memory specs' audio rate
OUT = Path(__file__).resolve().parents[1] / "docs" / "results" / "memory-doa.md"


def held_start(setting: str, scenario) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """The episode's stereo audio up to the release at the policy's rate, each step's end in it, and the tip."""
    audio, ends, tip = record_held_start(setting, scenario)
    audio_t = torchaudio.functional.resample(torch.from_numpy(audio).float(), FS, RATE)
    return audio_t, torch.from_numpy(ends * RATE // FS), tip


def true_cosine(tip: np.ndarray, clock_xy) -> float:
    ray = np.array([clock_xy[0], clock_xy[1], scene.SOUND_HEIGHT]) - (tip + scene.CAMERA_OFFSET)
    return float(ray[1] / np.linalg.norm(ray))


def latched(latch: BearingLatchMemory, audio: torch.Tensor, ends: torch.Tensor, tip: np.ndarray) -> tuple[float, float]:
    features = latch.episode_features(audio, ends)
    steps = features.shape[0]
    poses = torch.tensor(tip, dtype=torch.float32).expand(steps, 3)[None]
    state = latch.scan(features[None], poses, torch.ones(1, steps, dtype=torch.bool))
    _, cues, _ = latch.estimate(state)
    return float(cues[0, 0]), float(cues[0, 1])  # ILD / 20 dB, delay / its largest


def cross_validated_errors(x: np.ndarray, y: np.ndarray, folds: int = 5) -> np.ndarray:
    """Held-out errors of a least-squares line through ``x`` [n, k] (plus a constant), ``folds``-fold."""
    design = np.c_[np.ones(len(x)), x]
    order = np.random.default_rng(0).permutation(len(x))
    errors = np.empty(len(x))
    for k in range(folds):
        test = order[k::folds]
        train = np.setdiff1d(order, test)
        w, *_ = np.linalg.lstsq(design[train], y[train], rcond=None)
        errors[test] = design[test] @ w - y[test]
    return errors


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fresh", type=int, default=40, help="fresh episodes per setting besides the fixed ten")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    torch.set_num_threads(1)
    latch = BearingLatchMemory(BearingLatchParams(), width=16, sample_rate=RATE, state_dim=4, audio_channels=2,
                               control_rate=20.0)
    rows = []
    for setting in MEMORY_SETTINGS:
        scenarios = list(scenario_set(setting)) + [sample_scenario(setting, 700_000 + i) for i in range(args.fresh)]
        for sc in scenarios:
            audio, ends, tip = held_start(setting, sc)
            ild, lag = latched(latch, audio, ends, tip)
            rows.append({"setting": setting, "left": sc.clock_side == "left", "ild": ild, "lag": lag,
                         "cos": true_cosine(tip, sc.clock_xy)})
        print(f"{setting}: {len(scenarios)} episodes", flush=True)

    cos = np.array([r["cos"] for r in rows])
    left = np.array([r["left"] for r in rows])
    cues = np.array([[r["ild"], r["lag"]] for r in rows])
    sign = np.where(cues[:, 0] > 0, 1.0, -1.0)  # louder on the left: the source is on the left (+y)
    magnitude = np.abs(cos)
    side_only = sign * magnitude.mean() - cos
    readout = sign * (magnitude + cross_validated_errors(np.abs(cues), magnitude)) - cos
    settings = np.array([r["setting"] for r in rows])

    def rms(v):
        return float(np.sqrt(np.mean(np.square(v))))

    lines = [
        "# What the latch knows of the clock's direction at the release",
        "",
        f"`python bench/memory_doa.py --fresh {args.fresh}` on {cpu_label()}. The truth is the cosine of the angle "
        "between the microphones' axis and the ray to the clock's sound, from where the arm was held "
        "(what a perfect pair of microphones measures). Read-out: the ILD's sign, and a line through the latched ILD's "
        "and delay's magnitudes (5-fold cross-validated over all the episodes); side only: the ILD's sign and the "
        "mean magnitude.",
        "",
        "| setting | episodes | side by ILD | side by delay | read-out error (rms) | side-only error (rms) |",
        "|---|---|---|---|---|---|",
    ]
    for setting in [*MEMORY_SETTINGS, "all"]:
        m = np.ones(len(rows), bool) if setting == "all" else settings == setting
        ild_right = int(((cues[m, 0] > 0) == left[m]).sum())
        lag_right = int(((cues[m, 1] < 0) == left[m]).sum())
        lines.append(f"| {setting} | {int(m.sum())} | {ild_right}/{int(m.sum())} | {lag_right}/{int(m.sum())} | "
                     f"{rms(readout[m]):.3f} | {rms(side_only[m]):.3f} |")
    lines += ["", f"The true cosine's magnitude over all episodes: {np.abs(cos).min():.2f} to {np.abs(cos).max():.2f}."]
    text = "\n".join(lines) + "\n"
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
