"""``soundact ablate --data DIR``: Table I: train every spec with seeds, evaluate, table, verdicts and plot."""

from __future__ import annotations

from pathlib import Path


def run(args) -> int:
    from ..experiments.ablate import TABLE_I, run_matrix, write_table
    from ..specs import BUILTIN_SPECS

    rows = [r for r in TABLE_I if not args.only or r.spec in args.only]
    table = run_matrix(args.data, args.out, specs_dir=args.specs or BUILTIN_SPECS, profile=args.profile,
                       seeds=tuple(range(args.seeds)), rows=rows, device=args.device, max_steps=args.max_steps,
                       max_episodes=args.episodes, fresh_episodes=args.fresh_episodes,
                       progress=not args.no_progress)
    paths = write_table(table, Path(args.out))
    print(paths["md"].read_text())
    print(paths["verdicts_md"].read_text())
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0


def _count(text: str) -> int:
    import argparse

    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return n


def add_parser(sub) -> None:
    p = sub.add_parser("ablate", help="run the ablation matrix of Table I (resumable)")
    p.add_argument("--data", required=True, help="episode dataset to train on")
    p.add_argument("--out", default="runs/ablation", help="folder for runs, table and plot")
    p.add_argument("--specs", help="folder of the Table I spec files (default: the built-in ones)")
    p.add_argument("--profile", help="profile overlaid on every spec: a YAML path or a built-in name (cpu on a CPU)")
    p.add_argument("--seeds", type=int, default=3, help="training seeds per spec (the paper: 3)")
    p.add_argument("--only", nargs="+", help="only rows of these spec names")
    p.add_argument("--max-steps", type=int, help="cap optimizer steps per run")
    p.add_argument("--episodes", type=int, help="cap the fixed evaluation episodes per setting (the paper: 10)")
    p.add_argument("--fresh-episodes", type=_count, default=40, metavar="N",
                   help="in distribution, N more episodes per seed drawn like the training ones, with seeds "
                        "the dataset never used (0: only the fixed ten)")
    p.add_argument("--device")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)
