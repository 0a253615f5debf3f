"""Staging: a user's folder is replaced only once its replacement is whole, and what a killed process left beside
it is tidied without losing the user's data."""

from __future__ import annotations

import subprocess
import sys

import pytest

from soundact.staging import recover, staged_folder


def test_a_failure_inside_the_block_leaves_the_target_untouched(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("the user's")
    with pytest.raises(RuntimeError, match="boom"), staged_folder(out) as tmp:
        tmp.mkdir()
        (tmp / "new.txt").write_text("half")
        raise RuntimeError("boom")
    assert [p.name for p in tmp_path.iterdir()] == ["out"]
    assert (out / "mine.txt").read_text() == "the user's"


def test_the_new_folder_replaces_the_old_one_when_complete(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with staged_folder(out) as tmp:
        tmp.mkdir()
        (tmp / "new.txt").write_text("new")
        assert (out / "old.txt").is_file()  # still there while the new one is written
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return int(proc.stdout)


def test_leftovers_of_a_killed_process_are_tidied(tmp_path):
    out, pid = tmp_path / "out", _dead_pid()
    out.mkdir()
    (out / "current.txt").write_text("x")
    (tmp_path / f".out.partial-{pid}").mkdir()  # killed while writing
    (tmp_path / f".out.replaced-{pid}").mkdir()  # killed after its swap finished, before removing the old copy
    recover(out)
    assert [p.name for p in tmp_path.iterdir()] == ["out"] and (out / "current.txt").is_file()


def test_an_old_folder_moved_aside_by_an_unfinished_swap_is_put_back(tmp_path):
    out, pid = tmp_path / "out", _dead_pid()
    aside = tmp_path / f".out.replaced-{pid}"
    aside.mkdir()
    (aside / "mine.txt").write_text("the user's")
    with staged_folder(out) as tmp:  # the next command over the same target first restores it, then replaces it
        assert (out / "mine.txt").read_text() == "the user's"
        tmp.mkdir()
    assert list(out.iterdir()) == [] and [p.name for p in tmp_path.iterdir()] == ["out"]


def test_a_live_process_s_staging_folder_is_left_alone(tmp_path):
    import os

    out = tmp_path / "out"
    live = tmp_path / f".out.partial-{os.getppid()}"  # a process that is running (this test's parent)
    live.mkdir()
    recover(out)
    assert live.is_dir()


def test_a_leftover_of_an_earlier_process_with_this_pid_is_not_mistaken_for_ours(tmp_path):
    """In a container every run can have the same pid: a dead run's aside copy under this pid is still restored."""
    import os

    out = tmp_path / "out"
    aside = tmp_path / f".out.replaced-{os.getpid()}-0badc0de"
    aside.mkdir()
    (aside / "mine.txt").write_text("the user's")
    recover(out)
    assert (out / "mine.txt").read_text() == "the user's" and not aside.exists()


def test_a_symlinked_target_is_replaced_where_it_points(tmp_path):
    real = tmp_path / "disk" / "store"
    real.mkdir(parents=True)
    (real / "old.txt").write_text("old")
    link = tmp_path / "store"
    link.symlink_to(real)
    with staged_folder(link) as tmp:
        tmp.mkdir()
        (tmp / "new.txt").write_text("new")
    assert link.is_symlink() and sorted(p.name for p in link.iterdir()) == ["new.txt"]
    assert sorted(p.name for p in (tmp_path / "disk").iterdir()) == ["store"]
