"""``soundact distill RUN --steps N --out RUN2``: a trained diffusion policy into a flow head of 1-2 steps."""

from __future__ import annotations

import json
from pathlib import Path

from . import CliError
from .flags import COUNT, WORKERS


def run(args) -> int:
    from ..checkpoint import CheckpointError, load_policy
    from ..data.store import DatasetError
    from ..train.distill import DistillationError, student_spec
    from ..train.run_folder import RUN_FILE
    from ..train.trainer import Trainer

    teacher_path = Path(args.run)
    try:
        teacher = load_policy(teacher_path, device="cpu")
    except CheckpointError as exc:
        raise CliError(str(exc)) from None
    data = args.data or _recorded_data(teacher_path, RUN_FILE)
    try:
        spec = student_spec(teacher.spec, args.steps, str(teacher_path))
        out = Path(args.out)
        result = Trainer(spec, data, out, device=args.device, max_steps=args.max_steps, num_workers=args.workers,
                         progress=not args.no_progress, overwrite=args.overwrite, teacher=teacher,
                         teacher_steps=args.teacher_steps).run()
    except (DistillationError, DatasetError) as exc:
        raise CliError(str(exc)) from None
    print(f"distilled {teacher.spec.name} into {spec.name}: {result.steps} steps, final loss {result.final_loss:.4f}, "
          f"{result.seconds:.0f} s; checkpoint {result.run_dir / 'model.safetensors'}")
    return 0


def _recorded_data(run: Path, run_file: str) -> str:
    """The dataset the teacher was trained on, from its run record."""
    record = run / run_file if run.is_dir() else run.parent / run_file
    try:
        path = json.loads(record.read_text())["data"]["path"]
    except (OSError, ValueError, KeyError, TypeError):
        raise CliError(f"{run}: no run record ({record}) says which dataset it was trained on; pass --data") from None
    if not Path(path).exists():
        raise CliError(f"{run}: it was trained on {path}, which is not there (any more); pass --data")
    return str(path)


def add_parser(sub) -> None:
    p = sub.add_parser("distill", help="distil a trained diffusion policy into a flow head that samples in 1-2 steps "
                                       "(reflow; resumes like training)")
    p.add_argument("run", help="the teacher: a run folder (or its model.safetensors) with a diffusion head")
    p.add_argument("--steps", type=COUNT, required=True, help="the student's sampling steps (1 or 2)")
    p.add_argument("--out", required=True, help="the student's run folder (an existing one is resumed)")
    p.add_argument("--data", help="episode dataset (default: the one the teacher's run record names)")
    p.add_argument("--teacher-steps", type=COUNT, help="the teacher's sampling steps (default: its spec's)")
    p.add_argument("--max-steps", type=COUNT, help="stop after this many optimizer steps (default: the spec's epochs)")
    p.add_argument("--workers", type=WORKERS, default=0)
    p.add_argument("--device")
    p.add_argument("--overwrite", action="store_true", help="start afresh over the run folder --out holds")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)
