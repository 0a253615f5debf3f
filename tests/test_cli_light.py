"""`soundact --help` and the parser must not load torch, MuJoCo or gymnasium (they cost seconds to import)."""

from __future__ import annotations

import subprocess
import sys

HEAVY = ("torch", "mujoco", "gymnasium", "timm", "diffusers")


def test_help_imports_no_heavy_module():
    code = (
        "import sys\n"
        "from soundact.cli import main\n"
        "try:\n"
        "    main(['--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        f"print('LOADED=' + ','.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = out.stdout.rsplit("LOADED=", 1)[1].strip()
    assert "usage: soundact" in out.stdout
    assert loaded == "", f"--help imported {loaded}"


def test_every_subcommand_help_is_light():
    code = (
        "import sys\n"
        "from soundact.cli import build_parser\n"
        "p = build_parser()\n"
        f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"building the parser imported {out.stdout.strip()}"
