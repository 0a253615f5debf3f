"""The ``soundact`` command. Each sub-command lives in its own module with ``add_parser(subparsers)``."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from ..errors import SoundactError

# modules under soundact.cli, each contributing sub-commands
COMMAND_MODULES = [
    "components",
    "spec",
    "train",
    "distill",
    "eval",
    "ablate",
    "demo",
    "sim",
    "bench",
    "data",
    "robot",
]


class CliError(SoundactError):
    """An error the user can fix; printed without a traceback."""


def add_inference_flags(p: argparse.ArgumentParser) -> None:
    """``--compile``, ``--head-weights`` and ``--inference-steps``, shared by the commands that run a policy (eval,
    run)."""
    from .flags import COUNT
    p.add_argument("--compile", action="store_true",
                   help="run the diffusion head's denoising step through torch.compile (on the bf16 weight copies "
                        "where those are used): faster chunks after a one-off compilation of tens of seconds at "
                        "start-up (falls back to eager with a warning)")
    p.add_argument("--head-weights", choices=["auto", "fp32", "int8"], default="auto",
                   help="the diffusion head's large convolutions on a CPU: auto (bf16 copies where the precision "
                        "is bf16 and the CPU has native bf16, else fp32), fp32, or int8 copies (a quarter of the "
                        "bytes, on any CPU; coarser, so check success before relying on it; with --compile only "
                        "on CPUs with AMX-INT8 or AVX512-VNNI)")
    p.add_argument("--inference-steps", type=COUNT, metavar="N",
                   help="sample the head in N steps instead of its spec's (diffusion: denoising steps, at most its "
                        "training timesteps; flow: solver steps, 1-100)")


def apply_inference_flags(policy, args: argparse.Namespace) -> None:
    """What ``add_inference_flags`` asked for, applied to a loaded policy (before it runs)."""
    on_cpu = str(args.device or "cpu").startswith("cpu")
    if args.head_weights == "int8" and not on_cpu:
        raise CliError(f"--head-weights int8 is a CPU path (its int8 GEMMs are oneDNN's and fbgemm's); on --device "
                       f"{args.device} the head runs its own weights: leave the flag out")
    if args.compile and args.head_weights == "int8" and on_cpu:
        from ..precision import native_int8_gemm

        ok, why = native_int8_gemm()
        if not ok:
            raise CliError(f"--compile and --head-weights int8 do not combine on this CPU: {why}, so int8 runs on "
                           "fbgemm, whose packed weight a compiled step cannot take; use one or the other")
    policy.set_head_weights(args.head_weights)
    if getattr(args, "inference_steps", None) is not None:
        try:
            policy.set_inference_steps(args.inference_steps)
        except ValueError as exc:
            raise CliError(f"--inference-steps: {exc}") from None
    if args.compile:
        policy.compile_for_inference(args.device, args.precision)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="soundact", description="soundact: robot manipulation policies that hear in stereo and see through a wrist camera"
    )
    loud = parser.add_mutually_exclusive_group()
    loud.add_argument("-v", "--verbose", dest="log_verbosity", action="store_const", const=1, default=0,
                      help="debug messages too")
    loud.add_argument("-q", "--quiet", dest="log_verbosity", action="store_const", const=-1,
                      help="warnings and errors only")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(f"{__name__}.{name}").add_parser(sub)
    return parser


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is when a record arrives (tests and notebooks swap it)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value):
        pass


def configure_logging(verbosity: int = 0) -> None:
    """soundact's own loggers to stderr: INFO by default, DEBUG with -v, WARNING with -q (other libraries'
    loggers keep Python's default, warnings only)."""
    logger = logging.getLogger("soundact")
    logger.setLevel(logging.DEBUG if verbosity > 0 else logging.WARNING if verbosity < 0 else logging.INFO)
    if not any(isinstance(h, _StderrHandler) for h in logger.handlers):
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
        logger.addHandler(handler)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure_logging(args.log_verbosity)
    try:
        return int(args.func(args) or 0)
    # every deliberate error is a SoundactError (a missing input file too); anything else is a bug: traceback
    except (SoundactError, FileNotFoundError) as exc:
        print(f"soundact {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
