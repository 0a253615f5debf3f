"""A counted round of bad inputs and faults across the library: every case's outcome, and a table by area.

    python bench/fault_round.py                       # the full round (several hundred cases; ~10-20 min)
    python bench/fault_round.py --areas datasets --per-area 20
    python bench/fault_round.py --seed 7              # a different draw of the generated cases

Each area module in ``bench/faults/`` generates its cases from a seeded ``numpy`` generator (so a round is
reproducible and another ``--seed`` is a fresh round) and adds the fixed regression examples of earlier rounds.
``bench/faults/harness.py`` says how an outcome is classified. The table goes to stdout and, with ``--out``, to
a Markdown file beside a CSV of every case (area, outcome, case, detail).

The round runs in one process (the CLI through ``soundact.cli.main``), one case at a time, each in its own
temporary folder. Exit status 1 if any case was lost, a traceback or silent.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(1, str(Path(__file__).resolve().parents[1] / "tests"))  # the fuzz suite's shared helpers
os.environ.setdefault("MUJOCO_GL", "egl")

import importlib  # noqa: E402

from faults.harness import OUTCOMES, Result, run_case  # noqa: E402
from faults.stores import Pristine  # noqa: E402

AREAS = {"datasets": 90, "runs": 50, "lerobot": 70, "robot": 65, "checkpoints": 50, "api": 90}
BAD = ("lost", "traceback", "silent")


def cpu_name() -> str:
    """The CPU's model name, family and model (a name such as "AMD EPYC" alone covers several kinds)."""
    fields: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            fields.setdefault(key.strip(), value.strip())
    except OSError:
        return platform.processor() or platform.machine()
    name = fields.get("model name", platform.machine())
    return f"{name}, family {fields.get('cpu family', '?')} model {fields.get('model', '?')}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--areas", nargs="+", choices=list(AREAS), default=list(AREAS))
    ap.add_argument("--per-area", type=int, help="generated cases per area (default: each area's own count)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, help="Markdown table (a CSV of every case is written beside it)")
    ap.add_argument("--show", choices=OUTCOMES, nargs="*", default=list(BAD) + ["misleading"],
                    help="outcomes whose cases are printed with their detail")
    args = ap.parse_args(argv)

    import logging

    logger = logging.getLogger("soundact")
    level = logger.level
    logger.setLevel(logging.ERROR)  # the cases' own INFO lines would bury the table (restored at the end)
    try:
        return _run(args)
    finally:
        logger.setLevel(level)


def _run(args) -> int:
    results: list[Result] = []
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fault-round-") as tmp:
        root = Path(tmp)
        pristine = Pristine(root / "pristine")
        (root / "pristine").mkdir()
        counter = iter(range(10**9))

        def new_dir() -> Path:
            d = root / f"case{next(counter):04d}"
            d.mkdir()
            return d

        for area in args.areas:
            module, default = importlib.import_module(f"faults.{area}"), AREAS[area]
            rng = np.random.default_rng([args.seed, list(AREAS).index(area)])
            area_cases = module.cases(rng, pristine, new_dir, args.per_area or default)
            for case in area_cases:
                r = run_case(case)
                results.append(r)
                if r.outcome in args.show:
                    print(f"[{r.outcome}] {case.area}: {case.name}\n    {r.detail.strip()[:600]}", flush=True)
            done = [r for r in results if r.case.area == area]
            print(f"{area}: {len(done)} cases, " + ", ".join(
                f"{o} {sum(r.outcome == o for r in done)}" for o in OUTCOMES if any(r.outcome == o for r in done)),
                flush=True)
    elapsed = time.perf_counter() - started
    table = render(results, args, elapsed)
    print(table)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table)
        with open(args.out.with_suffix(".csv"), "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["area", "outcome", "case", "seconds", "detail"])
            for r in results:
                w.writerow([r.case.area, r.outcome, r.case.name, f"{r.seconds:.2f}", r.detail.strip()[:400]])
    return 1 if any(r.outcome in BAD for r in results) else 0


def render(results: list[Result], args, elapsed: float) -> str:
    cols = ["clear", "misleading", "traceback", "silent", "lost", "handled"]
    head = ("| area | cases | clear | misleading | traceback | silent | lost | correctly accepted |\n"
            "|---|---|---|---|---|---|---|---|\n")
    rows = []
    for area in [*args.areas, "total"]:
        rs = results if area == "total" else [r for r in results if r.case.area == area]
        counts = [sum(r.outcome == c for r in rs) for c in cols]
        label = f"**{area}**" if area == "total" else area
        rows.append(f"| {label} | {len(rs)} | " + " | ".join(str(c) for c in counts) + " |")
    return (f"Fault round, seed {args.seed}: {len(results)} cases in {elapsed / 60:.1f} min on {cpu_name()} "
            f"({os.cpu_count()} CPUs), python bench/fault_round.py --seed {args.seed}\n\n"
            + head + "\n".join(rows) + "\n")


if __name__ == "__main__":
    sys.exit(main())
