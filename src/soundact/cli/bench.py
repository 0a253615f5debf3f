"""``soundact bench``: floors, chunk latency by part, training throughput, simulator speed; optional LeRobot."""

from __future__ import annotations

from .flags import COUNT


def run(args) -> int:
    from ..benchmark.report import check_bench_device, run_bench
    from ..errors import SoundactError

    try:
        check_bench_device(args.device)
    except ValueError as exc:  # before anything is measured: "soundact bench: error: --device ..."
        raise SoundactError(str(exc)) from exc
    md = run_bench(args.out, args.csv, lerobot_python=args.lerobot, repeats=args.repeats,
                   paper_train_batch=args.paper_train_batch, quick=args.quick, rounds=args.rounds,
                   device=args.device, simulator=not args.no_sim,
                   log=(lambda *_: None) if args.no_progress else print)
    print(md)
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="measure this machine's floors and the policy's speed against them")
    p.add_argument("--out", default="docs/performance.md", help="markdown report (a CSV and JSON go beside it)")
    p.add_argument("--csv", help="CSV path (default: beside --out)")
    p.add_argument("--lerobot", metavar="PYTHON",
                   help="an interpreter with lerobot 0.4.4: runs its DiffusionPolicy at the same architecture")
    p.add_argument("--repeats", type=COUNT, default=5, help="timed repeats per figure (the median is reported)")
    p.add_argument("--device", default="cpu",
                   help="cpu, cuda or cuda:N: where every figure runs (the floors are that device's; the simulator "
                        "stays on the CPU)")
    p.add_argument("--paper-train-batch", type=COUNT, default=None,
                   help="batch for the paper-size training figure (default 8 on a CPU, where its spec's 64 takes "
                        "minutes per step; the spec's own on a GPU)")
    p.add_argument("--rounds", type=COUNT, default=3,
                   help="with --lerobot: rounds of our chunk and LeRobot's taken in turn (the speed-up's median)")
    p.add_argument("--quick", action="store_true", help="only ours@cpu, fewer repeats (a smoke run)")
    p.add_argument("--no-sim", action="store_true", help="skip the simulator's speed (it needs MuJoCo)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)
