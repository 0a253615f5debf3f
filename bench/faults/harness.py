"""The fault round's harness: a case, how it is run, and how its outcome is classified.

A case hands the library one bad input or fault (through the CLI in this process, or the documented API) and
says what a good answer is:

- ``expect="refuse"``: a ``SoundactError`` (through the CLI: exit 2 with one ``soundact CMD: error:`` line, or
  argparse's usage error) whose message names every string in ``names`` (the file, field or array, and what was
  expected);
- ``expect="accept"``: the call returns and ``check(result)`` holds (a round trip that is the identity, a valid
  edge case that works).

The outcome, worst first (one per case):

- ``lost``: a file the user had (``watch``) changed or vanished (new files beside it are not a loss);
- ``traceback``: any other exception, a hang, or a CLI exit that is neither 0 nor a one-line error;
- ``silent``: a refusal was due and the call returned, or an accepted call's result is wrong;
- ``misleading``: refused, but the message does not name what it must;
- ``clear``: refused, naming what it must;
- ``handled``: accepted and right.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fuzz.fuzz_common import Hang, time_limit  # the fuzz suite's hang guard (tests/ is on the path)
from soundact import SoundactError

OUTCOMES = ("clear", "misleading", "traceback", "silent", "lost", "handled")
CASE_SECONDS = 120.0


@dataclass
class Case:
    area: str
    name: str
    call: Callable[[], Any]
    names: tuple[str, ...] = ()
    expect: str = "refuse"
    check: Callable[[Any], None] | None = None
    watch: tuple[Path, ...] = ()


@dataclass
class CliResult:
    code: int
    out: str
    err: str


@dataclass
class Result:
    case: Case
    outcome: str
    detail: str = ""
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)


def cli(*argv: object) -> CliResult:
    """``soundact ARGV`` in this process, its output captured (argparse's exit included)."""
    from soundact.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:  # argparse: 2 with its usage line
            code = exc.code if isinstance(exc.code, int) else 1
    return CliResult(int(code or 0), out.getvalue(), err.getvalue())


def snapshot(paths: Iterable[Path]) -> dict[str, str]:
    """Every file under the watched paths -> a hash of its bytes ("gone" where a watched path is missing)."""
    seen: dict[str, str] = {}
    for root in paths:
        root = Path(root)
        if not root.exists():
            seen[str(root)] = "gone"
            continue
        files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
        for p in files:
            seen[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
    return seen


def _refusal_of(result: Any) -> tuple[str | None, str | None]:
    """(refusal message, traceback text) of a CLI result; (None, None) when it succeeded."""
    if not isinstance(result, CliResult):
        return None, None
    text = result.err + result.out
    if "Traceback" in text:
        return None, text[-1500:]
    if result.code == 0:
        return None, None
    errors = [line for line in result.err.splitlines() if ": error: " in line]
    if result.code == 2 and errors:
        return "\n".join(errors), None
    return None, f"exit {result.code} without a one-line error:\n{text[-1500:]}"


def run_case(case: Case) -> Result:
    import time

    before = snapshot(case.watch)
    start = time.perf_counter()
    message: str | None = None
    crash: str | None = None
    result: Any = None
    try:
        with time_limit(CASE_SECONDS):
            result = case.call()
    except SoundactError as exc:
        message = str(exc) or "(empty message)"
    except Hang as exc:
        crash = f"hang: {exc}"
    except Exception as exc:  # noqa: BLE001 - the point: anything but a SoundactError is a failure
        crash = f"{type(exc).__name__}: {exc}\n{traceback.format_exc()[-1200:]}"
    seconds = time.perf_counter() - start
    if message is None and crash is None:
        message, crash = _refusal_of(result)
    after = snapshot(case.watch)
    # lost: a file the user had changed or vanished (files added beside theirs are not a loss)
    changed = sorted(k for k, h in before.items() if after.get(k) != h)
    if changed:
        return Result(case, "lost", f"changed or removed: {changed[:4]}", seconds)
    if crash is not None:
        return Result(case, "traceback", crash, seconds)
    if case.expect == "refuse":
        if message is None:
            return Result(case, "silent", f"accepted: {_short(result)}", seconds)
        missing = [n for n in case.names if n.lower() not in message.lower()]
        if missing:
            return Result(case, "misleading", f"does not name {missing}: {message}", seconds)
        return Result(case, "clear", message, seconds)
    if message is not None:
        return Result(case, "misleading", f"refused a valid input: {message}", seconds)
    try:
        if case.check is not None:
            case.check(result)
    except AssertionError as exc:
        return Result(case, "silent", f"wrong result: {exc}", seconds)
    return Result(case, "handled", _short(result), seconds)


def _short(result: Any) -> str:
    if isinstance(result, CliResult):
        return f"exit {result.code}: {(result.err or result.out).strip().splitlines()[-1:] or ''}"
    text = repr(result)
    return text if len(text) < 200 else text[:200] + "..."
