"""``soundact run CHECKPOINT --rig rig.yaml`` and ``soundact record --rig rig.yaml --out STORE``: the robot kit."""

from __future__ import annotations

from pathlib import Path

from . import CliError, add_inference_flags, apply_inference_flags
from .flags import COUNT, SEED


def _prompt(i: int) -> None:
    input(f"episode {i}: reset the scene, then press Enter (Ctrl-C stops; the arm is stopped first) ")


def _run(args) -> int:
    from ..checkpoint import CheckpointError, load_policy
    from ..robot.loop import run_policy
    from ..robot.rig import load_rig

    rig = load_rig(args.rig)
    try:
        policy = load_policy(args.checkpoint, device=args.device)
    except CheckpointError as exc:
        raise CliError(str(exc)) from None
    apply_inference_flags(policy, args)
    result = run_policy(policy, rig, use_async=args.use_async, device=args.device, episodes=args.episodes,
                        max_steps=args.max_steps, precision=args.precision,
                        prompt=None if args.no_prompt else _prompt)
    if result.report is not None:
        r = result.report
        print(f"{r.setting}: SR {r.sr:.2f}  PSR {r.psr:.2f}  ({len(r.episodes)} episodes)")
        if args.out:
            from ..experiments.evaluate import write_report

            Path(args.out).mkdir(parents=True, exist_ok=True)
            write_report(r, Path(args.out) / f"run-{r.setting}.json")
    else:
        for e in result.episodes:
            print(f"episode {e['episode']}: {e['steps']} steps")
    s = result.stats
    print(f"{s.steps} control steps, {s.overruns} overrun(s), {result.clamped} clamped command(s)")
    return 0


def _record(args) -> int:
    from ..robot.loop import record_demonstrations
    from ..robot.rig import load_rig

    rig = load_rig(args.rig)
    try:
        res = record_demonstrations(rig, args.out, episodes=args.episodes, scripted=args.scripted,
                                    max_steps=args.max_steps, seed=args.seed, discard_partial=args.discard_partial,
                                    prompt=None if args.no_prompt else _prompt)
    except BaseException as exc:
        kept_so_far = getattr(exc, "record_result", None)
        if kept_so_far is not None:
            kept = f"{len(kept_so_far.saved)} finished episode(s) kept in {args.out}"
            kept += "; the interrupted one " + (f"saved as partial (episode {kept_so_far.partial})"
                                                if kept_so_far.partial is not None else "discarded")
            import sys

            print(kept, file=sys.stderr)
        raise
    print(f"{args.out}: {len(res.saved)} episode(s) recorded")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="drive a rig's arm with a trained policy (a sim rig scores like eval)")
    p.add_argument("checkpoint", help="model.safetensors, or the run folder holding it")
    p.add_argument("--rig", required=True, help="rig file (YAML): devices, latencies, workspace, limits")
    p.add_argument("--async", dest="use_async", action="store_true",
                   help="predict the next chunk in the background (AsyncPolicyRunner)")
    p.add_argument("--episodes", type=COUNT, help="sim: the first N scenarios; real: episodes to run (default 1)")
    p.add_argument("--max-steps", type=COUNT, help="steps per episode (real default: one minute)")
    p.add_argument("--out", help="folder for the run-<setting>.json report (sim rig)")
    p.add_argument("--device", default="cpu")
    add_inference_flags(p)
    p.add_argument("--precision", choices=["auto", "fp32", "bf16"])
    p.add_argument("--no-prompt", action="store_true", help="do not wait for Enter before each real episode")
    p.set_defaults(func=_run)

    r = sub.add_parser("record", help="record demonstrations from a rig into an episode store (synchronised)")
    r.add_argument("--rig", required=True, help="rig file (YAML)")
    r.add_argument("--out", required=True, help="dataset folder (zarr); an existing one is appended to")
    r.add_argument("--episodes", type=COUNT, default=1)
    r.add_argument("--scripted", action="store_true", help="sim rig: the scripted expert demonstrates")
    r.add_argument("--max-steps", type=COUNT, help="steps per episode (real default: 30 s)")
    r.add_argument("--seed", type=SEED, default=0, help="sim rig: episode i plays scenario seed SEED + i")
    r.add_argument("--discard-partial", action="store_true",
                   help="drop an episode cut short by a failure or Ctrl-C (default: keep it, flagged partial)")
    r.add_argument("--no-prompt", action="store_true", help="do not wait for Enter before each real episode")
    r.set_defaults(func=_record)
