"""Plain helpers for the tests (importable: pytest puts tests/ on sys.path)."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "specs"
CPU_PROFILE = SPECS / "profiles" / "cpu.yaml"


def write_distribution(root: Path, name: str, version: str, entry_points: dict[str, dict[str, str]]) -> Path:
    """A ``.dist-info`` folder that importlib.metadata discovers like an installed package's."""
    info = root / f"{name.replace('-', '_')}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    lines = []
    for group, eps in entry_points.items():
        lines.append(f"[{group}]")
        lines += [f"{k} = {v}" for k, v in eps.items()]
    (info / "entry_points.txt").write_text("\n".join(lines) + "\n")
    return info
