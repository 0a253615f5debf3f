"""What every fuzz test shares: seeded settings, a per-case time limit, the refusal checks, file snapshots.

The rule each case is held to: bad input ends in a ``SoundactError`` (through the CLI: a non-zero exit with a
``soundact <command>: error:`` line and no traceback), never another exception, never a hang, and nothing on disk
is changed by a refused call.
"""

from __future__ import annotations

import contextlib
import hashlib
import signal
from collections.abc import Callable
from pathlib import Path

from hypothesis import HealthCheck, settings

from soundact import SoundactError

# seeded (the same cases every run), no example database written into the checkout, no per-example deadline
# (the first example pays for imports): the hang guard below is the time limit
_FUZZ = settings(
    derandomize=True,
    database=None,
    deadline=None,
    print_blob=False,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.data_too_large,
                           HealthCheck.filter_too_much],
)


def fuzz(examples: int) -> settings:
    """The shared settings with this many generated cases."""
    return settings(_FUZZ, max_examples=examples)


CASE_SECONDS = 20.0


class Hang(AssertionError):
    """A case that did not finish within its time limit."""


@contextlib.contextmanager
def time_limit(seconds: float = CASE_SECONDS, what: str = "case"):
    """Fail (rather than hang the run) when the body takes longer than ``seconds`` (main thread only)."""

    def expire(signum, frame):
        raise Hang(f"{what} did not finish within {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def refused(call: Callable[[], object], what: str, kind: type[SoundactError] = SoundactError) -> SoundactError:
    """Run ``call`` (in a time limit) and return the SoundactError it must raise; anything else fails the case."""
    with time_limit(what=what):
        try:
            result = call()
        except kind as exc:
            assert str(exc).strip(), f"{what}: empty error message"
            return exc
        except Hang:
            raise
        except Exception as exc:  # noqa: BLE001 - the point: anything but a SoundactError is a failure
            raise AssertionError(f"{what}: raised {type(exc).__name__} (not a {kind.__name__}): {exc}") from exc
    raise AssertionError(f"{what}: accepted (returned {type(result).__name__}), expected a {kind.__name__}")


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    """``soundact ARGV`` in this process: (exit code, stdout, stderr), in a time limit."""
    from soundact.cli import main

    capsys.readouterr()
    with time_limit(what=f"soundact {' '.join(argv)}"):
        code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def assert_cli_refused(argv: list[str], capsys, command: str) -> str:
    """The CLI refuses: exit 2, its first stderr line is ``soundact COMMAND: error: ...``, no traceback."""
    code, out, err = run_cli(argv, capsys)
    assert code == 2, f"soundact {' '.join(argv)}: exit {code}\n{err}"
    # log lines (INFO: ...) may come first; the error is one "soundact COMMAND: error: ..." line
    assert any(line.startswith(f"soundact {command}: error: ") for line in err.splitlines()), err
    assert "Traceback" not in err + out, err
    return err


def snapshot(root: str | Path) -> dict[str, str]:
    """Every file under ``root`` (or ``root`` itself) -> a hash of its bytes: what "nothing was written" compares."""
    root = Path(root)
    files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
    return {str(p.relative_to(root) if p != root else p.name): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in files}


def split_safetensors(raw: bytes) -> tuple[dict, bytes]:
    """A safetensors file's JSON header and the bytes after it (the tensors' data)."""
    import json
    import struct

    (n,) = struct.unpack("<Q", raw[:8])
    return json.loads(raw[8 : 8 + n]), raw[8 + n :]


def join_safetensors(header: dict, body: bytes) -> bytes:
    import json
    import struct

    text = json.dumps(header).encode()
    return struct.pack("<Q", len(text)) + text + body
