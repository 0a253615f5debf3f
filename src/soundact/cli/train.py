"""``soundact train SPEC --data DIR --out RUN``: behaviour cloning with resumable checkpoints."""

from __future__ import annotations

from pathlib import Path

from . import CliError
from .flags import COUNT, SEED, WORKERS


def run(args) -> int:
    from ..data.store import DatasetError
    from ..specs import load_spec
    from ..train.trainer import train

    spec = load_spec(args.spec, *overlays_from_args(args))
    out = Path(args.out or Path("runs") / spec.name)
    try:
        result = train(spec, args.data, out, device=args.device, max_steps=args.max_steps,
                       num_workers=args.workers, progress=not args.no_progress, overwrite=args.overwrite,
                       tensorboard=False if args.no_tensorboard else None)
    except DatasetError as exc:
        raise CliError(str(exc)) from None
    print(f"trained {spec.name}: {result.steps} steps, final loss {result.final_loss:.4f}, "
          f"{result.seconds:.0f} s; checkpoint {result.run_dir / 'model.safetensors'}")
    return 0


def overlays_from_args(args) -> list[str]:
    """The overlays the flags ask for, in the order they apply: profiles, then --epochs/--batch-size/--seed,
    then every --set. Each is validated with the whole spec (``--epochs 0`` names ``training.epochs``)."""
    overlays = list(args.profile or [])
    flags = {key: getattr(args, key, None) for key in ("epochs", "batch_size", "seed")}  # train's own flags
    overlays += [f"training.{key}={value}" for key, value in flags.items() if value is not None]
    for text in args.set or []:
        if "=" not in text:
            raise CliError(f"--set {text!r}: expected key.path=value, e.g. --set training.lr=3e-4")
        overlays.append(text)
    return overlays


def add_overlay_arguments(p) -> None:
    """--profile (repeatable) and --set key.path=value (repeatable): the spec overlays, applied in order."""
    p.add_argument("--profile", action="append", metavar="PROFILE",
                   help="overlay on the spec: a YAML path or a built-in name (cpu, tiny); repeat to stack them in order")
    p.add_argument("--set", action="append", metavar="KEY.PATH=VALUE",
                   help="one field, after the profiles: training.lr=3e-4, head.params.down_dims=[16,32], "
                        "components.stft_magnitude.mlp_hidden=64 (the value is read as YAML); repeatable")


def add_parser(sub) -> None:
    p = sub.add_parser("train", help="train a spec on an episode dataset (resumes an interrupted run)")
    p.add_argument("spec", help="spec YAML, or a built-in spec name (ours, vision_only, ...)")
    p.add_argument("--data", required=True, help="episode dataset (zarr folder)")
    p.add_argument("--out", help="run folder (default runs/<spec name>); an existing one is resumed")
    add_overlay_arguments(p)
    p.add_argument("--epochs", type=int, help="same as --set training.epochs=N")
    p.add_argument("--batch-size", type=int, help="same as --set training.batch_size=N")
    p.add_argument("--seed", type=SEED, help="same as --set training.seed=N")
    p.add_argument("--max-steps", type=COUNT, help="stop after this many optimizer steps")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh in --out, replacing the run (trained model, training state, log) it holds")
    p.add_argument("--device", help="cpu, cuda, cuda:1 ... (default: cuda if available)")
    p.add_argument("--workers", type=WORKERS, default=0, help="DataLoader worker processes")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--no-tensorboard", action="store_true",
                   help="no TensorBoard events (by default written to RUN/tensorboard when tensorboard is installed)")
    p.set_defaults(func=run)
