"""``soundact sim collect|bench|render|levels``: expert demonstrations, speed, and the simulator's doc figures."""

from __future__ import annotations

from pathlib import Path

from . import CliError
from .flags import COUNT, IMAGE_SIZE, SEED, float_in


def _collect(args) -> int:
    from ..sim.collect import collect

    env_kwargs = {}
    if args.distractor_dir:
        env_kwargs["distractor_dir"] = args.distractor_dir
    store = collect(  # its errors (SimError, DatasetError) are SoundactErrors: one line from main()
        args.out, args.episodes, image_size=args.image_size, seed=args.seed, setting=args.setting,
        env_kwargs=env_kwargs, progress=not args.no_progress, sides=args.sides, memory_mix=args.memory_mix,
        memory_search=args.memory_search,
    )
    failed = sum(not store.episode_info(i).get("success", True) for i in range(store.num_episodes))
    print(f"{store.path}: {store.num_episodes} episodes, {store.num_steps} steps" + (f", {failed} failed" if failed else ""))
    return 0


def _bench(args) -> int:
    from ..sim import bench

    if args.steps < 20:
        raise CliError(f"--steps must be at least 20, got {args.steps}")
    if args.repeats < 1:
        raise CliError(f"--repeats must be at least 1, got {args.repeats}")
    rows = bench.run(steps=args.steps, resets=args.resets, repeats=args.repeats)
    bench.write_report(rows, args.steps, Path(args.out), Path(args.plot) if args.plot else None)
    print(bench.table(rows, args.steps))
    print(f"wrote {args.out}" + (f" and {args.plot}" if args.plot else ""))
    return 0


def _render(args) -> int:
    from ..sim.figures import wrist_views

    print(f"wrote {wrist_views(Path(args.out), args.image_size)}")
    return 0


def _levels(args) -> int:
    from ..sim.figures import levels_figure

    print(f"wrote {levels_figure(Path(args.out))}")
    return 0


def add_parser(sub) -> None:
    from ..settings import SETTINGS

    p = sub.add_parser("sim", help="the simulated ring-off task: collect demonstrations, benchmark, figures")
    s = p.add_subparsers(dest="sim_command", required=True)

    c = s.add_parser("collect", help="write expert episodes to a dataset (resumes an interrupted run)")
    c.add_argument("--out", required=True, help="dataset folder (zarr); an existing one is continued")
    c.add_argument("--episodes", type=COUNT, default=80, help="episodes in total (default 80, as in the paper)")
    c.add_argument("--image-size", type=IMAGE_SIZE, default=224, help="wrist image side in pixels (default 224)")
    c.add_argument("--seed", type=SEED, default=0, help="episode i comes from seed SEED + i (default 0)")
    c.add_argument("--setting", choices=SETTINGS, default="in_distribution", help="scenario distribution")
    c.add_argument("--distractor-dir", help="a folder of WAV files (ESC-50 layout or plain) for distractor sounds")
    c.add_argument("--sides", choices=["alternate", "random"], default="alternate",
                   help="where the clock is: alternate (left, right, left, ...: balanced demonstrations; default) "
                        "or random (each seed draws its side, as datasets written before this option did)")
    c.add_argument("--memory-mix", type=float_in(0, 1), default=0.0, metavar="SHARE",
                   help="share of episodes drawn from the memory settings (the clock stops, the arm is held until "
                        "it has been silent 2.5 s); default 0: the paper's data")
    c.add_argument("--memory-search", choices=["privileged", "across_first"], default="privileged",
                   help="the expert's path in those episodes: privileged (towards the clock once seen; default) or "
                        "across_first (across at a fixed depth until level with the clock, then along x: a path a "
                        "policy that heard only the side can imitate)")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")
    c.set_defaults(func=_collect)

    b = s.add_parser("bench", help="environment steps per second by component; writes a table (and a plot)")
    b.add_argument("--steps", type=COUNT, default=200, help="steps per configuration and repeat (default 200)")
    b.add_argument("--repeats", type=COUNT, default=3, help="round-robin repeats; the median is reported (default 3)")
    b.add_argument("--resets", type=COUNT, default=3, help="resets timed per configuration (default 3)")
    b.add_argument("--out", default="bench/sim_speed.md", help="markdown table (default bench/sim_speed.md)")
    b.add_argument("--plot", default="docs/img/sim_speed.png", help="bar chart PNG ('' for none)")
    b.set_defaults(func=_bench)

    r = s.add_parser("render", help="figure of wrist views along an expert episode")
    r.add_argument("--out", default="docs/img/sim_wrist.png")
    r.add_argument("--image-size", type=IMAGE_SIZE, default=224)
    r.set_defaults(func=_render)

    lv = s.add_parser("levels", help="figure of the two channels' levels as the arm sweeps past the clock")
    lv.add_argument("--out", default="docs/img/sim_levels.png")
    lv.set_defaults(func=_levels)
