"""``soundact ablate --data DIR``: Table I (or, with ``--table II``, the audio-memory table): train every spec with
seeds, evaluate, table, verdicts and plot."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import SoundactError
from .flags import COUNT, float_in, int_in


def run(args) -> int:
    if args.claims:
        return run_claims(args.pytest_args)
    if args.pytest_args:
        raise SoundactError(f"unexpected arguments {' '.join(args.pytest_args)} "
                         "(only --claims takes pytest arguments, after --)")
    if not args.data:
        raise SoundactError("--data is required (unless --claims)")
    from ..experiments import table2
    from ..experiments.ablate import TABLE_I, run_matrix, write_table
    from ..experiments.executors import make_executor
    from ..specs import BUILTIN_SPECS

    second = args.table == "II"
    all_rows = table2.TABLE_II if second else TABLE_I
    known = sorted({r.spec for r in all_rows})
    unknown = sorted(set(args.only or ()) - set(known))
    if unknown:
        raise SoundactError(f"--only: Table {args.table} has no spec {', '.join(unknown)}; its specs: {', '.join(known)}")

    executor = make_executor(args.executor, address=args.ray_address, cpus_per_task=args.cpus_per_task,
                             gpus_per_task=args.gpus_per_task)
    rows = [r for r in all_rows if not args.only or r.spec in args.only]
    table = run_matrix(args.data, args.out, specs_dir=args.specs or BUILTIN_SPECS, profile=args.profile,
                       seeds=tuple(range(args.seeds)), rows=rows, device=args.device, max_steps=args.max_steps,
                       max_episodes=args.episodes, fresh_episodes=args.fresh_episodes,
                       progress=not args.no_progress and args.executor == "local", executor=executor)
    if second:
        paths = write_table(table, Path(args.out), title=table2.TITLE, claims=table2.MEMORY_CLAIMS,
                            claims_title=table2.CLAIMS_TITLE)
    else:
        paths = write_table(table, Path(args.out))
    print(paths["md"].read_text())
    print(paths["verdicts_md"].read_text())
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0


def claims_tests() -> Path | None:
    """The claims suite's folder: a checkout's tests/claims (the package is installed from it), else None."""
    here = Path(__file__).resolve().parents[3] / "tests" / "claims"
    return here if (here / "conftest.py").is_file() else None


def run_claims(extra: list[str]) -> int:
    """``pytest -m claims`` on the claims suite: the paper's claims at toy scale, in a few minutes."""
    import subprocess
    import sys

    folder = claims_tests()
    if folder is None:
        raise SoundactError("--claims: the claims tests ship with a checkout of soundact (tests/claims), "
                         "not with the installed package; run it from a checkout installed with pip install -e")
    try:
        import pytest  # noqa: F401
    except ImportError:
        raise SoundactError("--claims needs pytest: pip install -e \".[dev]\"") from None
    root = folder.parents[1]
    cmd = [sys.executable, "-m", "pytest", str(folder), "-m", "claims", *extra]
    print(" ".join(cmd), flush=True)
    return subprocess.call(cmd, cwd=root)


def add_parser(sub) -> None:
    p = sub.add_parser("ablate", help="run the ablation matrix of Table I (resumable), or its claims as tests")
    p.add_argument("--table", choices=("I", "II"), default="I",
                   help="I: the paper's Table I (default); II: beyond the paper, the audio memories against no "
                        "memory and the oracles, in distribution and in the memory settings (train on a "
                        "--memory-mix dataset; docs/memory.md)")
    p.add_argument("--data", help="episode dataset to train on (required, except with --claims)")
    p.add_argument("--out", default="runs/ablation", help="folder for runs, table and plot")
    p.add_argument("--specs", help="folder of the Table I spec files (default: the built-in ones)")
    p.add_argument("--profile", help="profile overlaid on every spec: a YAML path or a built-in name (cpu on a CPU)")
    p.add_argument("--seeds", type=COUNT, default=3, help="training seeds per spec (the paper: 3)")
    p.add_argument("--only", nargs="+", help="only rows of these spec names")
    p.add_argument("--max-steps", type=COUNT, help="cap optimizer steps per run")
    p.add_argument("--episodes", type=COUNT, help="cap the fixed evaluation episodes per setting (the paper: 10)")
    p.add_argument("--fresh-episodes", type=int_in(0), default=40, metavar="N",
                   help="in distribution (and in the memory settings), N more episodes per seed drawn like the "
                        "training ones, with seeds the dataset never used (0: only the fixed ten)")
    p.add_argument("--device")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="where the (spec, seed) tasks run: one after another here (local), or in parallel on a "
                        "Ray cluster (ray; pip install \"soundact[ray]\")")
    p.add_argument("--ray-address", metavar="ADDRESS",
                   help="with --executor ray: a running cluster's address (default: start a local one)")
    p.add_argument("--cpus-per-task", type=COUNT, metavar="N",
                   help="torch threads per task; with ray also the CPUs each task asks for (ray default: 1; "
                        "local default: torch's own)")
    p.add_argument("--gpus-per-task", type=float_in(0, 64), default=0.0, metavar="G",
                   help="with --executor ray: GPUs each task asks for (e.g. 1 with --device cuda)")
    p.add_argument("--claims", action="store_true",
                   help="instead of the matrix, run the paper's claims as a test suite at toy scale "
                        "(pytest -m claims on tests/claims; a few minutes); arguments after -- go to pytest")
    p.add_argument("pytest_args", nargs="*", help=argparse.SUPPRESS)
    p.set_defaults(func=run)
