"""What the docs promise a reader: a README short enough to read (the details live in docs/), no pointer to a file
a user does not have, and no one machine's name in the code (figures belong in docs/ tables that name the CPU;
instruction-set names such as AMX are features the code detects, not machines)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 150
MACHINE_NAMES = re.compile(r"xeon|epyc|ryzen|threadripper", re.IGNORECASE)
UNSHIPPED = re.compile(r"\.\./shared|BRIEF\.md|soundact-paper\.md")


def shipped_text_files() -> list[Path]:
    docs = [ROOT / "README.md", ROOT / "CONTRIBUTING.md", *sorted((ROOT / "docs").rglob("*.md"))]
    return docs + sorted((ROOT / "src" / "soundact").rglob("*.py"))


def test_the_readme_is_under_150_lines():
    n = len((ROOT / "README.md").read_text().splitlines())
    assert n < README_MAX_LINES, f"README.md has {n} lines; move detail into docs/ (the limit is {README_MAX_LINES})"


def test_no_machine_is_named_in_the_code():
    found = [f"{p.relative_to(ROOT)}:{i}" for p in sorted((ROOT / "src" / "soundact").rglob("*.py"))
             for i, line in enumerate(p.read_text().splitlines(), 1) if MACHINE_NAMES.search(line)]
    assert not found, f"a machine named in src/ (its figures belong in docs/performance.md): {found}"


def test_nothing_points_to_a_file_users_do_not_have():
    found = [f"{p.relative_to(ROOT)}:{i}" for p in shipped_text_files()
             for i, line in enumerate(p.read_text().splitlines(), 1) if UNSHIPPED.search(line)]
    assert not found, f"pointers to files that do not ship with soundact: {found}"


def test_the_checks_see_what_they_look_for():
    assert MACHINE_NAMES.search("measured on an Intel Xeon") and UNSHIPPED.search("see ../shared/BRIEF.md")
    assert not MACHINE_NAMES.search("AMX-INT8 or AVX512-VNNI")
