"""``soundact demo [--quick]``: collect simulated demos, train the CPU profile of ours, print SR / PSR."""

from __future__ import annotations


def run(args) -> int:
    from ..experiments.demo import run_demo
    from ..specs import BUILTIN_SPECS

    r = run_demo(args.out, quick=args.quick, specs_dir=args.specs or BUILTIN_SPECS, device=args.device,
                 progress=not args.no_progress, head=args.head)
    print(f"{r['spec']}: in-distribution SR {r['sr']:.2f}  PSR {r['psr']:.2f}  over {r['eval_episodes']} episodes "
          f"(collect {r['collect_s']:.0f} s, train {r['train_s']:.0f} s, eval {r['eval_s']:.0f} s; "
          f"total {r['total_s']:.0f} s)")
    missed = [o["scenario"] for o in r["outcomes"] if not o["success"]]
    if missed:
        print(f"missed: {', '.join(missed)}")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="the main job: simulated demos -> train (CPU profile) -> evaluate")
    p.add_argument("--quick", action="store_true", help="the same path at toy sizes (about 2 minutes)")
    p.add_argument("--out", default="runs/demo")
    p.add_argument("--specs", help="folder holding ours.yaml and profiles/cpu.yaml (default: the built-in ones)")
    p.add_argument("--head", help="swap the action head by name (e.g. mlp); default: the spec's diffusion head")
    p.add_argument("--device")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)
