"""``soundact eval CHECKPOINT --setting NAME``: closed-loop SR / PSR on the simulator."""

from __future__ import annotations

from pathlib import Path

from . import CliError, add_inference_flags, apply_inference_flags
from .flags import COUNT, IMAGE_SIZE


def run(args) -> int:
    from ..checkpoint import CheckpointError, load_policy
    from ..experiments.evaluate import evaluate, write_report
    from ..settings import MEMORY_SETTINGS, SETTINGS

    try:
        policy = load_policy(args.checkpoint, device=args.device)
    except CheckpointError as exc:
        raise CliError(str(exc)) from None
    apply_inference_flags(policy, args)
    settings = {"all": list(SETTINGS), "memory": list(MEMORY_SETTINGS)}.get(args.setting, [args.setting])
    for setting in settings:
        report = evaluate(policy, setting, image_size=args.image_size, n_action_steps=args.n_action_steps,
                          max_episodes=args.episodes, video=args.video if setting == settings[0] else None,
                          device=args.device, progress=not args.no_progress, precision=args.precision)
        print(f"{setting}: SR {report.sr:.2f}  PSR {report.psr:.2f}  ({len(report.episodes)} episodes)")
        if args.out:
            Path(args.out).mkdir(parents=True, exist_ok=True)
            write_report(report, Path(args.out) / f"eval-{setting}.json")
    return 0


def add_parser(sub) -> None:
    from ..settings import ALL_SETTINGS

    p = sub.add_parser("eval", help="evaluate a checkpoint on the simulator's settings (SR and PSR)")
    p.add_argument("checkpoint", help="model.safetensors, or the run folder holding it")
    p.add_argument("--setting", default="in_distribution", choices=[*ALL_SETTINGS, "all", "memory"],
                   help="one setting; all: the paper's four; memory: the five where the sound stops before the clock "
                        "can be seen (docs/simulator.md)")
    p.add_argument("--episodes", type=COUNT, help="only the first N scenarios of the setting")
    p.add_argument("--n-action-steps", type=COUNT, help="steps executed per predicted chunk (default: the spec's)")
    p.add_argument("--image-size", type=IMAGE_SIZE, help="render size (default: the policy's image size)")
    p.add_argument("--video", metavar="FILE",
                   help="save the first episode here: FILE.mp4 is the wrist view with the stereo track the policy "
                        "heard and L/R level meters (needs PyAV: pip install av); FILE.gif, or no PyAV, a GIF "
                        "without sound")
    p.add_argument("--out", help="folder for eval-<setting>.json reports")
    p.add_argument("--device", default="cpu")
    add_inference_flags(p)
    p.add_argument("--precision", choices=["auto", "fp32", "bf16"],
                   help="inference precision (default: fp32 for an fp32-trained policy, else what this device "
                        "runs natively)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)
