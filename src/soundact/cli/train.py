"""``soundact train SPEC --data DIR --out RUN``: behaviour cloning with resumable checkpoints."""

from __future__ import annotations

from pathlib import Path

from . import CliError


def run(args) -> int:
    from ..data.store import DatasetError
    from ..specs import load_spec
    from ..train.trainer import train

    spec = load_spec(args.spec, profile=args.profile)
    overrides = {k: v for k, v in (("epochs", args.epochs), ("seed", args.seed), ("batch_size", args.batch_size))
                 if v is not None}
    if overrides:
        spec = spec.model_copy(update={"training": spec.training.model_copy(update=overrides)})
    out = Path(args.out or Path("runs") / spec.name)
    try:
        result = train(spec, args.data, out, device=args.device, max_steps=args.max_steps,
                       num_workers=args.workers, progress=not args.no_progress, overwrite=args.overwrite)
    except DatasetError as exc:
        raise CliError(str(exc)) from None
    print(f"trained {spec.name}: {result.steps} steps, final loss {result.final_loss:.4f}, "
          f"{result.seconds:.0f} s; checkpoint {result.run_dir / 'model.safetensors'}")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("train", help="train a spec on an episode dataset (resumes an interrupted run)")
    p.add_argument("spec", help="spec YAML, or a built-in spec name (ours, vision_only, ...)")
    p.add_argument("--data", required=True, help="episode dataset (zarr folder)")
    p.add_argument("--out", help="run folder (default runs/<spec name>); an existing one is resumed")
    p.add_argument("--profile", help="profile overlaid on the spec: a YAML path or a built-in name (cpu)")
    p.add_argument("--epochs", type=int)
    p.add_argument("--batch-size", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--max-steps", type=int, help="stop after this many optimizer steps")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh in --out, replacing the run (trained model, training state, log) it holds")
    p.add_argument("--device", help="cpu, cuda, cuda:1 ... (default: cuda if available)")
    p.add_argument("--workers", type=int, default=0, help="DataLoader worker processes")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)
