"""The ablation matrix of Table I: train every spec with several seeds, evaluate each row's setting, and write
the table (markdown and CSV), the verdicts on the paper's orderings (:mod:`.claims`) and a bar plot.

A cell (spec x setting) is reported as the paper does, mean ± sample std over seeds, and also with a 95 % Wilson
interval over all its episodes pooled and the successes per side. In distribution, each seed's policy also runs
``fresh_episodes`` episodes drawn like the training ones (seeds the dataset never used), because the paper's ten
fixed episodes alone move in steps of 0.1.

Every finished piece is kept on disk (``runs/<spec>-seed<k>/done.json``, ``eval-<setting>.json``,
``eval-in_distribution-fresh.json``), so the command can be stopped and run again: it skips what is done and
resumes an interrupted training run. The (spec, seed) tasks run one after another here or in parallel on a Ray
cluster (:mod:`.executors`); either way they write the same files.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..settings import MEMORY_SETTINGS
from ..specs import BUILTIN_SPECS, load_spec
from .claims import Counts, verdicts, write_verdicts
from .stats import sample_std, wilson
from .tasks import EvalJob, MatrixTask, TaskResult, run_task, task_is_done  # noqa: F401  (re-exported)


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
    Row(A, "Ours with token fusion (extra row)", "ours_tokens", "in_distribution", None),
    Row(A, "Ours with a flow head, 2 steps (extra row)", "ours_flow", "in_distribution", None),
    Row(B, "Log-Mel Spectrogram", "log_mel", "in_distribution", (0.37, 0.31, 0.27, 0.12)),
    Row(B, "4-Ch Spectrogram (Mag & Phase)", "mag_phase_4ch", "in_distribution", (0.17, 0.06, 0.13, 0.06)),
    Row(B, "2-Ch Spectrogram (Ours)", "ours", "in_distribution", (1.00, 0.00, 0.70, 0.20)),
    Row(C, "No Audio Augmentation", "no_audio_aug", "unseen_distractors", (0.20, 0.10, 0.13, 0.06)),
    Row(C, "Background Audio Augmentation", "background_aug", "unseen_distractors", (0.77, 0.21, 0.33, 0.15)),
    Row(C, "Spatial Audio Augmentation (Ours)", "ours", "unseen_distractors", (0.80, 0.10, 0.40, 0.10)),
    Row(C, "Spatial, independent s_L, s_R (extra row)", "spatial_aug", "unseen_distractors", None),
    Row(C, "Ours with a flow head, 2 steps (extra row)", "ours_flow", "unseen_distractors", None),
    Row(D, "Audio-Only (Stereo)", "audio_only", "clutter_decoy", (0.60, 0.20, 0.07, 0.12)),
    Row(D, "Stereo Audio-Visual (Ours)", "ours", "clutter_decoy", (0.40, 0.30, 0.23, 0.15)),
    Row(E, "Audio-Only (Stereo)", "audio_only", "random_init", (0.53, 0.12, 0.07, 0.06)),
    Row(E, "Stereo Audio-Visual (Ours)", "ours", "random_init", (0.80, 0.10, 0.43, 0.06)),
]

DEFAULT_SEEDS = (0, 1, 2)  # the paper's three training seeds
FRESH_SETTING = "in_distribution"  # the paper's only setting drawn like the training data, so its only one to widen
FRESH_FIRST_SEED = 100_000  # below the fixed sets' 1 000 000+, above any dataset of ordinary size
FRESH_SEED_STRIDE = 10_000  # training seed k draws from FRESH_FIRST_SEED + k * stride on


def widened(setting: str) -> bool:
    """Whether a setting's fixed ten get fresh episodes besides: in distribution, and the memory settings (drawn
    like the memory-mix training episodes; beyond the paper)."""
    return setting == FRESH_SETTING or setting in MEMORY_SETTINGS


def run_folder_name(spec_name: str, seed: int) -> str:
    """A task's run folder: a spec in a subfolder of the specs (``memory/ours+gru``) gets a flat name."""
    return f"{spec_name.replace('/', '-')}-seed{seed}"


def _fmt(mean: float, std: float) -> str:
    return f"{mean:.2f} ± {'–' if math.isnan(std) else f'{std:.2f}'}"


def fresh_scenarios(n: int, training_seed: int, exclude: set[int] | frozenset = frozenset(),
                    setting: str = FRESH_SETTING) -> list:
    """``n`` episodes of ``setting`` (alternating left, right) drawn like its training episodes, for training seed
    ``training_seed``'s policy, with scenario seeds outside ``exclude`` (the dataset's)."""
    from ..sim.scenarios import sample_scenario, sample_training_scenario

    out: list = []
    s = FRESH_FIRST_SEED + training_seed * FRESH_SEED_STRIDE
    while len(out) < n:
        if s not in exclude:
            side = ("left", "right")[len(out) % 2]
            sc = sample_training_scenario(s, side=side) if setting == FRESH_SETTING else sample_scenario(setting, s, side=side)
            out.append(replace(sc, name=f"{setting}-fresh/{len(out):02d}-{side}"))
        s += 1
    return out


def matrix_tasks(
    data: str | Path,
    out: str | Path,
    *,
    specs_dir: str | Path = BUILTIN_SPECS,
    profile: str | Path | None = None,
    seeds: tuple[int, ...] = DEFAULT_SEEDS,
    rows: list[Row] | None = None,
    device: str | None = None,
    max_steps: int | None = None,
    max_episodes: int | None = None,
    max_episode_steps: int | None = None,
    fresh_episodes: int = 40,
    overlay: str | Path | dict | None = None,
    progress: bool = True,
) -> list[MatrixTask]:
    """The (spec, seed) tasks ``rows`` need, in order (the arguments as :func:`run_matrix`'s)."""
    if fresh_episodes < 0:
        raise ValueError(f"fresh_episodes must be >= 0, got {fresh_episodes}")
    if not seeds:
        raise ValueError("seeds: need at least one training seed")
    from ..sim.scenarios import scenario_set

    rows = rows or TABLE_I
    out = Path(out)
    needed: dict[str, set[str]] = {}
    for r in rows:
        needed.setdefault(r.spec, set()).add(r.setting)
    exclude = _training_seeds(data) if fresh_episodes else set()
    image_size = _dataset_image_size(data)
    eval_kwargs = dict(image_size=image_size, progress=progress, max_episode_steps=max_episode_steps)
    bases = {name: _spec(Path(specs_dir) / f"{name}.yaml", profile, overlay) for name in needed}
    tasks = []
    # seed-major, so that a matrix stopped part-way has every spec at the same seeds
    for seed in seeds:
        for spec_name, settings in needed.items():
            base = bases[spec_name]
            spec = load_spec(base, f"training.seed={seed}")  # validated and recorded like any overlay
            jobs = []
            for setting in sorted(settings):
                jobs.append(EvalJob(setting, f"eval-{setting}.json", tuple(scenario_set(setting)[:max_episodes]), False))
                if widened(setting) and fresh_episodes:
                    jobs.append(EvalJob(setting, f"eval-{setting}-fresh.json",
                                        tuple(fresh_scenarios(fresh_episodes, seed, exclude, setting)), True))
            tasks.append(MatrixTask(spec_name, seed, spec, str(data), str(out / "runs" / run_folder_name(spec_name, seed)),
                                    tuple(jobs), device, max_steps, eval_kwargs, progress))
    return tasks


def run_matrix(data: str | Path, out: str | Path, *, executor=None, **options: Any) -> list[dict]:
    """Train and evaluate what ``rows`` need; one dict per row (see :func:`write_table`). ``options`` are
    :func:`matrix_tasks`' (rows, seeds, profile, ``fresh_episodes`` in-distribution episodes per seed besides the ten
    fixed ones (0: none), ``max_episodes`` capping the fixed ones, ``overlay`` a further profile: a name, path or
    dict; tests: ``tiny``). ``executor`` runs the (spec, seed) tasks (:mod:`.executors`; default: one after another
    in this process).
    """
    from .executors import LocalExecutor

    tasks = matrix_tasks(data, out, **options)
    rows, seeds = options.get("rows") or TABLE_I, options.get("seeds", DEFAULT_SEEDS)
    results = (executor or LocalExecutor()).map(tasks)
    outcomes: dict[tuple[str, str, int], list[tuple[bool, bool, str, bool]]] = {}
    steps: dict[str, set[int]] = {}
    for res in results:
        steps.setdefault(res.spec_name, set()).add(res.steps)
        for setting, eps in res.outcomes.items():
            outcomes[(res.spec_name, setting, res.seed)] = eps
    return [_table_row(r, [outcomes[(r.spec, r.setting, s)] for s in seeds], steps[r.spec]) for r in rows]


def _table_row(r: Row, per_seed: list[list[tuple[bool, bool, str, bool]]], steps: set[int]) -> dict:
    pooled = [e for eps in per_seed for e in eps]
    n = len(pooled)
    sr_k, psr_k = sum(e[0] for e in pooled), sum(e[1] for e in pooled)
    sr = [float(np.mean([e[0] for e in eps])) for eps in per_seed]
    psr = [float(np.mean([e[1] for e in eps])) for eps in per_seed]
    fixed = [np.mean([e[0] for e in eps if not e[3]]) for eps in per_seed]
    sr_lo, sr_hi = wilson(sr_k, n)
    psr_lo, psr_hi = wilson(psr_k, n)
    row = {
        "group": r.group, "method": r.label, "spec": r.spec, "setting": r.setting, "seeds": len(per_seed),
        "steps": "/".join(str(s) for s in sorted(steps)),
        "sr_mean": float(np.mean(sr)), "sr_std": sample_std(sr),
        "psr_mean": float(np.mean(psr)), "psr_std": sample_std(psr),
        "sr_fixed_mean": float(np.mean(fixed)),
        "episodes": n, "fresh_per_seed": sum(e[3] for e in per_seed[0]), "sr_k": sr_k, "psr_k": psr_k,
        "sr_lo": sr_lo, "sr_hi": sr_hi, "psr_lo": psr_lo, "psr_hi": psr_hi,
    }
    for side in ("left", "right"):
        eps = [e for e in pooled if e[2] == side]
        row[f"{side}_k"], row[f"{side}_n"] = sum(e[0] for e in eps), len(eps)
    fresh = [e for e in pooled if e[3]]  # the fresh episodes alone: the measure the memory targets are set in
    fresh_k = sum(e[0] for e in fresh)
    row["fresh_k"], row["fresh_n"] = fresh_k, len(fresh)
    row["fresh_lo"], row["fresh_hi"] = wilson(fresh_k, len(fresh)) if fresh else (None, None)
    row["paper_sr"] = _fmt(r.paper[0], r.paper[1]) if r.paper else ""
    row["paper_psr"] = _fmt(r.paper[2], r.paper[3]) if r.paper else ""
    return row


def cells(table: list[dict]) -> dict[tuple[str, str], Counts]:
    """The pooled counts of each (spec, setting) in a table (a spec's row appears once per group it is in)."""
    return {(r["spec"], r["setting"]): Counts(int(r["episodes"]), int(r["sr_k"]), int(r["psr_k"])) for r in table}


def _spec(path: Path, profile, overlay):
    # profile and overlay: each a YAML path, a built-in profile name or a mapping, applied in that order
    return load_spec(path, *[o for o in (profile, overlay) if o is not None])


def _dataset_image_size(data) -> int | None:
    from ..data.store import EpisodeStore

    shape = EpisodeStore.open(data).image_shape
    return int(shape[0]) if shape else None


def _training_seeds(data) -> set[int]:
    """The scenario seeds of the dataset's episodes (``collect`` records each), so fresh episodes avoid them."""
    from ..data.store import EpisodeStore

    store = EpisodeStore.open(data)
    seeds = set()
    for i in range(store.num_episodes):
        s = store.episode_info(i).get("seed")
        if isinstance(s, int) and not isinstance(s, bool):
            seeds.add(s)
    return seeds


def write_table(table: list[dict], out: str | Path, title: str = "Table I on the simulator",
                claims: list | None = None, claims_title: str = "The paper's orderings, checked") -> dict[str, Path]:
    """``table.md``, ``table.csv``, ``table.png`` and the verdicts of ``claims`` (default: the paper's orderings;
    ``verdicts.md``, ``verdicts.csv``) in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"csv": out / "table.csv", "md": out / "table.md", "png": out / "table.png"}
    with open(paths["csv"], "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)
    seeds = table[0]["seeds"]
    steps = sorted({s for r in table for s in str(r["steps"]).split("/")}, key=int)
    fresh = max((int(r["fresh_per_seed"]) for r in table), default=0)
    lines = [
        f"# {title}", "",
        f"SR, PSR: mean ± sample std (ddof = 1, as the paper) over {seeds} seed(s) of each seed's rate"
        f"{'' if seeds > 1 else ' (one seed: no spread)'}; 95 %: Wilson interval over all episodes of the cell pooled "
        f"over seeds (n); left, right: successes per side of the clock. Trained {'/'.join(steps)} optimizer "
        "steps per run. The paper's figures (3 seeds, 10 episodes each) beside ours.",
    ]
    if fresh:
        lines.append(f"In distribution (and in the memory settings): the fixed episodes plus {fresh} fresh ones per "
                     "seed (drawn like the training ones, seeds the dataset never used); `sr_fixed_mean` in the CSV "
                     "is the fixed ones alone; fresh: the fresh ones alone, pooled over seeds, with their Wilson "
                     "interval.")
    extra = " fresh | fresh 95 % |" if fresh else ""
    group = None
    for row in table:
        if row["group"] != group:
            group = row["group"]
            lines += ["", f"**{group}**", "",
                      "| method | SR | SR 95 % | PSR | PSR 95 % | n | left | right |" + extra + " SR (paper) | PSR (paper) |",
                      "|---|---|---|---|---|---|---|---|" + ("---|---|" if fresh else "") + "---|---|"]
        fresh_cells = ""
        if fresh:
            fresh_cells = (f" {row['fresh_k']}/{row['fresh_n']} | {row['fresh_lo']:.2f}-{row['fresh_hi']:.2f} |"
                           if row["fresh_n"] else " | |")
        lines.append(
            f"| {row['method']} | {_fmt(row['sr_mean'], row['sr_std'])} | {row['sr_lo']:.2f}-{row['sr_hi']:.2f} | "
            f"{_fmt(row['psr_mean'], row['psr_std'])} | {row['psr_lo']:.2f}-{row['psr_hi']:.2f} | {row['episodes']} | "
            f"{row['left_k']}/{row['left_n']} | {row['right_k']}/{row['right_n']} |{fresh_cells} {row['paper_sr']} | "
            f"{row['paper_psr']} |")
    paths["md"].write_text("\n".join(lines) + "\n")
    _plot(table, paths["png"])
    v = write_verdicts(verdicts(cells(table), claims), out, claims_title)
    paths["verdicts_md"], paths["verdicts_csv"] = v["md"], v["csv"]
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
    for dx, key, label in ((-0.2, "sr", "SR"), (0.2, "psr", "PSR")):
        err = [0.0 if math.isnan(r[f"{key}_std"]) else r[f"{key}_std"] for r in table]  # one seed: no bar
        ax.bar(x + dx, [r[f"{key}_mean"] for r in table], 0.4, yerr=err, capsize=3, label=label)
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
    seeds = table[0]["seeds"]
    ax.set_title(f"Table I on the simulator (bars: ours, mean ± sample std over {seeds} seed(s); markers: the paper)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
