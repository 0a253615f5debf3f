"""The memory settings' results of several runs, side by side, from their ``soundact eval`` reports.

Each ``NAME=FOLDER`` is a folder of ``eval-<setting>.json`` reports (``soundact eval RUN --setting memory --out
FOLDER``, and ``--setting in_distribution``). Per setting and run: SR with its 95 % Wilson interval, and, where the
reports record it, how often the tip first moved towards the clock's side (``first_side``: the side chosen, apart
from reaching the clock). Pooled over the five memory settings at the end. Prints the table and writes it to
``--out`` with the CPU's name.

    python bench/memory_table.py ours=runs/mem3/ours/eval latch=runs/mem3/latch/eval --out docs/results/memory-runs.md
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from soundact.benchmark.floors import cpu_label
from soundact.experiments.stats import wilson
from soundact.settings import MEMORY_SETTINGS

ROWS = ("in_distribution", *MEMORY_SETTINGS)


def read(folder: Path, setting: str) -> list[dict] | None:
    path = folder / f"eval-{setting}.json"
    return json.loads(path.read_text())["episodes"] if path.exists() else None


def cell(episodes: list[dict] | None) -> tuple[str, int, int, int, int]:
    if not episodes:
        return "-", 0, 0, 0, 0
    k, n = sum(e["success"] for e in episodes), len(episodes)
    sided = [e for e in episodes if "first_side" in e]
    right_side = sum(e.get("first_side") == e["scenario"].rsplit("-", 1)[-1] for e in sided)
    lo, hi = wilson(k, n)
    side = f"; side {right_side}/{len(sided)}" if sided else ""
    return f"{k / n:.2f} [{lo:.2f}, {hi:.2f}]{side}", k, n, right_side, len(sided)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", metavar="NAME=FOLDER")
    ap.add_argument("--out")
    a = ap.parse_args()
    runs = [(r.split("=", 1)[0], Path(r.split("=", 1)[1])) for r in a.runs]
    lines = [f"| setting | {' | '.join(name for name, _ in runs)} |", "|---|" + "---|" * len(runs)]
    pooled = {name: [0, 0, 0, 0] for name, _ in runs}
    for setting in ROWS:
        cells = []
        for name, folder in runs:
            text, k, n, s, m = cell(read(folder, setting))
            cells.append(text)
            if setting in MEMORY_SETTINGS:
                for i, x in enumerate((k, n, s, m)):
                    pooled[name][i] += x
        lines.append(f"| {setting} | {' | '.join(cells)} |")
    pooled_cells = []
    for name, _ in runs:
        k, n, s, m = pooled[name]
        lo, hi = wilson(k, n) if n else (float("nan"), float("nan"))
        pooled_cells.append(f"{k}/{n} [{lo:.2f}, {hi:.2f}]" + (f"; side {s}/{m}" if m else ""))
    lines.append(f"| memory settings, pooled | {' | '.join(pooled_cells)} |")
    text = (f"SR [95 % Wilson interval]; side: episodes whose first 5 cm across the table went towards the clock. "
            f"Evaluated on {cpu_label()}.\n\n" + "\n".join(lines) + "\n")
    print(text)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(text)


if __name__ == "__main__":
    main()
