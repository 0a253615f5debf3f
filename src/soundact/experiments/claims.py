"""The orderings Table I of the paper shows, checked against our pooled counts: holds / reversed / within noise.

Each comparison uses every episode of a cell pooled over seeds (successes ``k`` of ``n``) and its 95 % Wilson
interval. A claim ``a > b`` or ``a >= b`` *holds* when a's interval lies wholly above b's, is *reversed* when it
lies wholly below, and is *within noise* when the two overlap. ``>=`` reads the same as ``>``: an overlap is
consistent with ``>=`` (and with equality) but shows neither, so it is not called a hold. A threshold claim
(``a >= 0.9``) compares a's interval with the number the same way.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from .stats import wilson

HOLDS, REVERSED, NOISE, NOT_RUN = "holds", "reversed", "within noise", "not run"


@dataclass(frozen=True)
class Counts:
    """Episodes of one cell (spec x setting), pooled over seeds."""

    n: int
    success: int
    precise: int

    def k(self, metric: str) -> int:
        if metric not in ("sr", "psr"):
            raise ValueError(f"metric must be 'sr' or 'psr', got {metric!r}")
        return self.success if metric == "sr" else self.precise


@dataclass(frozen=True)
class Claim:
    key: str  # "(a) 1": the paper's ordering letter, then the comparison's number within it
    text: str
    metric: str  # "sr" or "psr"
    setting: str
    left: str  # spec name
    op: str  # ">" or ">="
    right: str | float  # a spec name, or a threshold


ID, UNSEEN, CLUTTER, RANDOM = "in_distribution", "unseen_distractors", "clutter_decoy", "random_init"
CLAIMS = [
    Claim("(a) 1", "ours > audio-only in SR", "sr", ID, "ours", ">", "audio_only"),
    Claim("(a) 2", "audio-only > vision-only in SR", "sr", ID, "audio_only", ">", "vision_only"),
    Claim("(b)", "ours > mono in SR", "sr", ID, "ours", ">", "av_mono"),
    Claim("(c)", "ours > audio-only in PSR", "psr", ID, "ours", ">", "audio_only"),
    Claim("(d) 1", "2-channel > log-mel in SR", "sr", ID, "ours", ">", "log_mel"),
    Claim("(d) 2", "2-channel > 4-channel in SR", "sr", ID, "ours", ">", "mag_phase_4ch"),
    Claim("(e) 1", "spatial >= background augmentation in SR, unseen distractors", "sr", UNSEEN, "ours", ">=",
          "background_aug"),
    Claim("(e) 2", "background > no augmentation in SR, unseen distractors", "sr", UNSEEN, "background_aug", ">",
          "no_audio_aug"),
    Claim("(f) 1", "clutter + decoy: audio-only >= ours in SR", "sr", CLUTTER, "audio_only", ">=", "ours"),
    Claim("(f) 2", "clutter + decoy: ours > audio-only in PSR", "psr", CLUTTER, "ours", ">", "audio_only"),
    Claim("(g)", "random initial poses: ours > audio-only in SR", "sr", RANDOM, "ours", ">", "audio_only"),
    Claim("(h)", "ours in distribution SR >= 0.9", "sr", ID, "ours", ">=", 0.9),
]


def compare(a: tuple[float, float], b: tuple[float, float]) -> str:
    """``a`` and ``b`` are (low, high) intervals (a number is the interval (x, x)): above, below or overlap."""
    if a[0] > b[1]:
        return HOLDS
    if a[1] < b[0]:
        return REVERSED
    return NOISE


def verdict(claim: Claim, cells: Mapping[tuple[str, str], Counts]) -> dict:
    """One row of the verdicts table: both sides' rates and intervals, and the verdict."""
    row = {"claim": claim.key, "ordering": claim.text, "metric": claim.metric.upper(), "setting": claim.setting}
    a = cells.get((claim.left, claim.setting))
    b = None if isinstance(claim.right, float) else cells.get((claim.right, claim.setting))
    if a is None or a.n == 0 or (not isinstance(claim.right, float) and (b is None or b.n == 0)):
        return {**row, "left": "", "right": "", "verdict": NOT_RUN}
    ia = wilson(a.k(claim.metric), a.n)
    row["left"] = _describe(claim.left, a.k(claim.metric), a.n, ia)
    if isinstance(claim.right, float):
        ib = (claim.right, claim.right)
        row["right"] = f"{claim.right:.2f}"
    else:
        assert b is not None  # the early return above
        ib = wilson(b.k(claim.metric), b.n)
        row["right"] = _describe(claim.right, b.k(claim.metric), b.n, ib)
    return {**row, "verdict": compare(ia, ib)}


def _describe(spec: str, k: int, n: int, interval: tuple[float, float]) -> str:
    return f"{spec} {k / n:.2f} ({k}/{n}; {interval[0]:.2f}-{interval[1]:.2f})"


def verdicts(cells: Mapping[tuple[str, str], Counts], claims: list[Claim] | None = None) -> list[dict]:
    return [verdict(c, cells) for c in (claims or CLAIMS)]


def write_verdicts(rows: list[dict], out: str | Path, title: str = "The paper's orderings, checked") -> dict[str, Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"csv": out / "verdicts.csv", "md": out / "verdicts.md"}
    with open(paths["csv"], "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = [f"# {title}", "",
             "Each side: rate (successes/episodes pooled over seeds; 95 % Wilson interval). Holds: the intervals are",
             "apart in the paper's direction; reversed: apart the other way; within noise: they overlap.", "",
             "| claim | ordering | left | right | verdict |", "|---|---|---|---|---|"]
    lines += [f"| {r['claim']} | {r['ordering']} | {r['left']} | {r['right']} | **{r['verdict']}** |" for r in rows]
    paths["md"].write_text("\n".join(lines) + "\n")
    return paths
