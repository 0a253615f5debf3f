"""Replacing what a user wrote only once its replacement is complete.

The rule every command that writes to a user's path follows: write the new folder into a hidden sibling of the
target, then swap it in. A failure, Ctrl-C or kill -9 before the swap leaves the target exactly as it was; the
swap itself moves the old folder aside first and removes it only after the new one is in place, so at no moment
is the only copy of the user's data being deleted.
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path

log = logging.getLogger(__name__)

_PARTIAL = ".partial-"
_REPLACED = ".replaced-"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def _sibling(out: Path, kind: str) -> Path:
    """A hidden sibling of ``out`` of this process: its pid (to tell a live writer's from a dead one's) and a random
    token (a container's processes often reuse one pid, so the pid alone could name a dead run's leftover)."""
    return out.parent / f".{out.name}{kind}{os.getpid()}-{secrets.token_hex(4)}"


def _leftovers(out: Path, kind: str) -> list[Path]:
    """Hidden siblings of ``out`` that a killed process left (``kind`` is ``_PARTIAL`` or ``_REPLACED``): those of
    a process that is gone, or of an earlier process with this one's pid (this process makes its own only after)."""
    found = []
    for p in out.parent.glob(f".{out.name}{kind}*"):
        pid = p.name[len(f".{out.name}{kind}"):].split("-", 1)[0]
        if pid.isdigit() and (int(pid) == os.getpid() or not _pid_alive(int(pid))):
            found.append(p)
    return found


def _remove(p: Path) -> None:
    if p.is_symlink() or not p.is_dir():
        p.unlink(missing_ok=True)
    else:
        shutil.rmtree(p, ignore_errors=True)


def recover(out: Path) -> None:
    """Tidy what a process killed while staging ``out`` left beside it: half-written folders are removed; an old
    folder moved aside by a swap that never finished is put back where ``out`` was (it is the user's data)."""
    for p in _leftovers(out, _PARTIAL):
        _remove(p)
    for p in _leftovers(out, _REPLACED):
        if out.exists() or out.is_symlink():
            _remove(p)
        else:
            p.rename(out)
            log.warning("%s: restored from %s, moved aside by a replacement that was killed before it finished", out, p)


def swap_in(new: Path, out: Path) -> None:
    """Move the complete folder ``new`` to ``out``, replacing whatever ``out`` was only once ``new`` is there."""
    old = _sibling(out, _REPLACED)
    moved = False
    if out.exists() or out.is_symlink():
        out.rename(old)
        moved = True
    try:
        new.rename(out)
    except BaseException:
        if moved:
            old.rename(out)
        raise
    if moved:
        _remove(old)


@contextlib.contextmanager
def staged_folder(out: str | Path) -> Iterator[Path]:
    """A fresh hidden sibling of ``out`` to write into. When the block ends without an error it replaces ``out``
    (:func:`swap_in`); on any error (or Ctrl-C) it is removed and ``out`` is left as it was."""
    out = Path(out)
    if out.is_symlink():  # write beside the folder the link points to, so the link stays right
        out = out.resolve()
    recover(out)
    tmp = _sibling(out, _PARTIAL)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    swap_in(tmp, out)
