"""The ablation matrix of Table I: train every spec with several seeds, evaluate each row's setting,
write the table (markdown and CSV, mean +- std over seeds, the paper's figures beside ours) and a bar plot.

Every finished piece is kept on disk (``runs/<spec>-seed<k>/done.json``, ``eval-<setting>.json``), so the
command can be stopped and run again: it skips what is done and resumes an interrupted training run.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..checkpoint import load_policy
from ..specs import BUILTIN_SPECS, apply_profile, find_spec_file, load_spec, read_yaml, resolve_spec
from ..train.trainer import train
from .evaluate import evaluate


@dataclass(frozen=True)
class Row:
    group: str
    label: str
    spec: str
    setting: str
    paper: tuple[float, float, float, float] | None  # SR mean, SR std, PSR mean, PSR std


A, B = "1 In-distribution: (a) modalities", "1 In-distribution: (b) audio representation"
C, D, E = "2 Unseen audio distractors: (c) augmentation", "3 Clutter + silent decoy: (d)", "4 Random initial poses: (e)"
TABLE_I = [
    Row(A, "Vision-Only", "vision_only", "in_distribution", (0.27, 0.21, 0.13, 0.15)),
    Row(A, "Audio-Only (Stereo)", "audio_only", "in_distribution", (0.73, 0.15, 0.17, 0.12)),
    Row(A, "Audio-Visual (Mono)", "av_mono", "in_distribution", (0.67, 0.15, 0.47, 0.15)),
    Row(A, "Stereo Audio-Visual (Ours)", "ours", "in_distribution", (1.00, 0.00, 0.70, 0.20)),
    Row(B, "Log-Mel Spectrogram", "log_mel", "in_distribution", (0.37, 0.31, 0.27, 0.12)),
    Row(B, "4-Ch Spectrogram (Mag & Phase)", "mag_phase_4ch", "in_distribution", (0.17, 0.06, 0.13, 0.06)),
    Row(B, "2-Ch Spectrogram (Ours)", "ours", "in_distribution", (1.00, 0.00, 0.70, 0.20)),
    Row(C, "No Audio Augmentation", "no_audio_aug", "unseen_distractors", (0.20, 0.10, 0.13, 0.06)),
    Row(C, "Background Audio Augmentation", "background_aug", "unseen_distractors", (0.77, 0.21, 0.33, 0.15)),
    Row(C, "Spatial Audio Augmentation (Ours)", "ours", "unseen_distractors", (0.80, 0.10, 0.40, 0.10)),
    Row(C, "Spatial, independent s_L, s_R (extra row)", "spatial_aug", "unseen_distractors", None),
    Row(D, "Audio-Only (Stereo)", "audio_only", "clutter_decoy", (0.60, 0.20, 0.07, 0.12)),
    Row(D, "Stereo Audio-Visual (Ours)", "ours", "clutter_decoy", (0.40, 0.30, 0.23, 0.15)),
    Row(E, "Audio-Only (Stereo)", "audio_only", "random_init", (0.53, 0.12, 0.07, 0.06)),
    Row(E, "Stereo Audio-Visual (Ours)", "ours", "random_init", (0.80, 0.10, 0.43, 0.06)),
]


def _fmt(mean: float, std: float) -> str:
    return f"{mean:.2f} ± {std:.2f}"


def run_matrix(
    data: str | Path,
    out: str | Path,
    *,
    specs_dir: str | Path = BUILTIN_SPECS,
    profile: str | Path | None = None,
    seeds: tuple[int, ...] = (0, 1, 2),
    rows: list[Row] | None = None,
    device: str | None = None,
    max_steps: int | None = None,
    max_episodes: int | None = None,
    max_episode_steps: int | None = None,
    overlay: dict | None = None,
    progress: bool = True,
) -> list[dict]:
    """Train and evaluate what ``rows`` need; ``overlay`` is a further profile (a dict) for tests."""
    rows = rows or TABLE_I
    out = Path(out)
    needed: dict[str, set[str]] = {}
    for r in rows:
        needed.setdefault(r.spec, set()).add(r.setting)
    scores: dict[tuple[str, str, int], tuple[float, float]] = {}
    for spec_name, settings in needed.items():
        base = _spec(Path(specs_dir) / f"{spec_name}.yaml", profile, overlay)
        for seed in seeds:
            spec = base.model_copy(update={"training": base.training.model_copy(update={"seed": seed})})
            run_dir = out / "runs" / f"{spec_name}-seed{seed}"
            done = run_dir / "done.json"
            if not done.exists():
                result = train(spec, data, run_dir, device=device, max_steps=max_steps, progress=progress)
                done.write_text(json.dumps({"steps": result.steps, "final_loss": result.final_loss}))
            policy = None
            for setting in sorted(settings):
                res_file = run_dir / f"eval-{setting}.json"
                if not res_file.exists():
                    policy = policy or load_policy(run_dir, device=device or "cpu")
                    report = evaluate(policy, setting, max_episodes=max_episodes, device=device or "cpu",
                                      image_size=_dataset_image_size(data), progress=progress,
                                      max_episode_steps=max_episode_steps)
                    res_file.write_text(json.dumps(report.to_json(), indent=2))
                res = json.loads(res_file.read_text())
                scores[(spec_name, setting, seed)] = (res["sr"], res["psr"])
    table = []
    for r in rows:
        vals = np.array([scores[(r.spec, r.setting, s)] for s in seeds])
        table.append({
            "group": r.group, "method": r.label, "spec": r.spec, "setting": r.setting, "seeds": len(seeds),
            "sr_mean": float(vals[:, 0].mean()), "sr_std": float(vals[:, 0].std()),
            "psr_mean": float(vals[:, 1].mean()), "psr_std": float(vals[:, 1].std()),
            "paper_sr": _fmt(r.paper[0], r.paper[1]) if r.paper else "",
            "paper_psr": _fmt(r.paper[2], r.paper[3]) if r.paper else "",
        })
    return table


def _spec(path: Path, profile, overlay: dict | None):
    if overlay is None:
        return load_spec(path, profile=profile)
    raw = read_yaml(path)
    if profile is not None:
        raw = apply_profile(raw, read_yaml(find_spec_file(profile, profile=True)))
    return resolve_spec(apply_profile(raw, overlay), f"{path} (+ profile, overlay)")


def _dataset_image_size(data) -> int | None:
    from ..data.store import EpisodeStore

    shape = EpisodeStore.open(data).image_shape
    return int(shape[0]) if shape else None


def write_table(table: list[dict], out: str | Path, title: str = "Table I on the simulator") -> dict[str, Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"csv": out / "table.csv", "md": out / "table.md", "png": out / "table.png"}
    with open(paths["csv"], "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)
    lines = [f"# {title}", "", f"Mean ± std over {table[0]['seeds']} seed(s); the paper's figures beside ours.", ""]
    group = None
    for row in table:
        if row["group"] != group:
            group = row["group"]
            lines += ["", f"**{group}**", "", "| method | SR (ours) | PSR (ours) | SR (paper) | PSR (paper) |",
                      "|---|---|---|---|---|"]
        lines.append(f"| {row['method']} | {_fmt(row['sr_mean'], row['sr_std'])} | "
                     f"{_fmt(row['psr_mean'], row['psr_std'])} | {row['paper_sr']} | {row['paper_psr']} |")
    paths["md"].write_text("\n".join(lines) + "\n")
    _plot(table, paths["png"])
    return paths


def _mean_std(text: str) -> tuple[float, float]:
    """"0.27 ± 0.21" -> (0.27, 0.21)."""
    mean, _, std = str(text).partition("±")
    return float(mean), float(std or 0.0)


def _plot(table: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [f"{r['group'].split(':')[-1].strip()[:3]} {r['method']}" for r in table]
    x = np.arange(len(table))
    fig, ax = plt.subplots(figsize=(max(8, 0.7 * len(table)), 4.5))
    ax.bar(x - 0.2, [r["sr_mean"] for r in table], 0.4, yerr=[r["sr_std"] for r in table], capsize=3, label="SR")
    ax.bar(x + 0.2, [r["psr_mean"] for r in table], 0.4, yerr=[r["psr_std"] for r in table], capsize=3, label="PSR")
    # the paper's figures as black markers over the bars, where the row has them
    for dx, key, marker in ((-0.2, "paper_sr", "D"), (0.2, "paper_psr", "o")):
        pts = [(i, *_mean_std(r[key])) for i, r in enumerate(table) if r[key]]
        if pts:
            i, m, sd = map(np.array, zip(*pts))
            ax.errorbar(i + dx, m, yerr=sd, fmt=marker, color="black", markersize=4, capsize=2, linewidth=0.8,
                        label=f"{key.split('_')[1].upper()} (paper)")
    ax.set_xticks(x, labels, rotation=60, ha="right", fontsize=8)
    ax.set_ylim(0, 1.22)  # room for the legend above the bars
    ax.set_ylabel("rate")
    ax.legend(fontsize=8, ncol=4, loc="upper center")
    ax.set_title("Table I on the simulator (bars: ours, mean ± std over seeds; markers: the paper)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
