"""The simulator's documentation figures: wrist views along an expert episode and the stereo levels of a sweep."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .env import BLOCK, RingOffEnv
from .expert import ScriptedExpert, run_episode
from .scenarios import Scenario, scenario_set
from .sounds import FS


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def wrist_views(out: Path, image_size: int = 224) -> Path:
    """Four wrist frames of an expert episode (start, clock entering view, above the tag, the press) + an overview."""
    plt = _plt()
    env = RingOffEnv(image_size=image_size, render_mode="rgb_array")
    s = scenario_set("in_distribution")[1]
    info, steps, last = run_episode(env, ScriptedExpert(), seed=s.seed, options={"scenario": s}, expert_seed=1, record=True)
    first_seen = next((i for i, (o, _) in enumerate(steps) if i > 0 and _seen(env, o)), len(steps) // 2)
    idx = [0, first_seen, max(first_seen + 1, len(steps) - 8)]
    frames = [steps[i][0]["image"] for i in idx] + [last["image"]]
    titles = [f"t = {i / 20:.2f} s" for i in idx] + [f"press, t = {len(steps) / 20:.2f} s"]
    overview = env.render()
    env.close()
    fig = plt.figure(figsize=(13, 3.6))
    gs = fig.add_gridspec(1, 6)
    for k, (img, title) in enumerate(zip(frames, titles)):
        ax = fig.add_subplot(gs[0, k])
        ax.imshow(img)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    ax = fig.add_subplot(gs[0, 4:])
    ax.imshow(overview)
    ax.set_title("third-person view at the press (not an observation)", fontsize=9)
    ax.axis("off")
    fig.suptitle(f"wrist camera ({image_size} px) along an expert episode, clock on the {s.clock_side}", fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def _seen(env: RingOffEnv, obs) -> bool:
    # a frame with the red tag in it (what a viewer would call "in view")
    img = obs["image"].astype(int)
    return bool(((img[..., 0] > 150) & (img[..., 1] < 60) & (img[..., 2] < 60)).sum() > 20)


def level_sweep(clock_xy=(0.52, 0.40), y_range=(-0.30, 0.75), speed: float = 0.01, **env_kwargs) -> dict:
    """Drive the arm sideways past the clock at constant height; per-block channel levels and the level difference.

    Returns tip y per block, broadband RMS level (dB full scale) per channel, and the level difference (left minus
    right, dB) in the band of the clock's fundamental.
    """
    env = RingOffEnv(render_image=False, **env_kwargs)
    s = Scenario(seed=7, setting="in_distribution", clock_xy=tuple(clock_xy), ee_start=(0.42, y_range[0], 0.25))
    obs, _ = env.reset(seed=7, options={"scenario": s})
    from .sounds import ClockSound

    freq = ClockSound.sample(np.random.default_rng(np.random.SeedSequence([s.seed, 0xA0D10]))).freq
    ys, blocks = [], []
    n = int(round((y_range[1] - y_range[0]) / speed))
    for _ in range(n):
        obs, _, term, trunc, _ = env.step(np.array([0.0, speed, 0.0], np.float32))
        ys.append(float(obs["state"][1]))
        blocks.append(obs["audio"])
        if term or trunc:
            break
    env.close()
    x = np.stack(blocks)  # [T, 2, BLOCK]
    rms = np.sqrt(np.mean(x.astype(np.float64) ** 2, axis=2))
    spec = np.abs(np.fft.rfft(x * np.hanning(BLOCK), axis=2)) ** 2
    f = np.fft.rfftfreq(BLOCK, 1 / FS)
    band = (f > freq * 0.93) & (f < freq * 1.07)
    e = spec[:, :, band].sum(axis=2)
    # the clock beeps on and off: judge the level difference on blocks with the tone present, smoothed over 0.5 s
    k = 10
    kern = np.ones(k) / k
    el = np.convolve(e[:, 0], kern, "same")
    er = np.convolve(e[:, 1], kern, "same")
    level = 20 * np.log10(np.maximum(rms, 1e-9))
    # the beeps come and go: show the loudest block of the last 0.5 s, the level a listener would report
    peak = np.stack([level[max(0, i - k + 1) : i + 1].max(axis=0) for i in range(len(level))])
    return {
        "y": np.array(ys),
        "level_db": level,
        "peak_db": peak,
        "band_ild_db": 10 * np.log10(np.maximum(el, 1e-20) / np.maximum(er, 1e-20)),
        "clock_y": clock_xy[1],
        "freq": freq,
    }


def levels_figure(out: Path) -> Path:
    plt = _plt()
    r = level_sweep()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.2), sharex=True)
    a1.plot(r["y"], r["level_db"][:, 0], color="#1f77b4", lw=0.5, alpha=0.35)
    a1.plot(r["y"], r["level_db"][:, 1], color="#d62728", lw=0.5, alpha=0.35)
    a1.plot(r["y"], r["peak_db"][:, 0], color="#1f77b4", lw=1.6, label="left mic (channel 0)")
    a1.plot(r["y"], r["peak_db"][:, 1], color="#d62728", lw=1.6, label="right mic (channel 1)")
    a1.axvline(r["clock_y"], color="k", ls=":", label="arm directly over the clock")
    a1.set_ylabel("level (dBFS): 50 ms blocks (thin),\nloudest block of last 0.5 s (bold)", fontsize=8)
    a1.set_ylim(-45, -5)
    a1.legend(fontsize=8, loc="lower right")
    a1.set_title("arm sweeping right-to-left past a ringing clock (clock at y = 0.40 m)", fontsize=10)
    a2.plot(r["y"], r["band_ild_db"], color="k", lw=1.2)
    a2.axhline(0, color="grey", lw=0.5)
    a2.axvline(r["clock_y"], color="k", ls=":")
    a2.set_ylabel(f"left - right (dB)\nat {r['freq']:.0f} Hz, 0.5 s mean")
    a2.set_xlabel("end-effector y (m); the clock is to the left (+y) until the dotted line")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
