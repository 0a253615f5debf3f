"""`soundact --help` and the parser must not load torch, MuJoCo or gymnasium (they cost seconds to import)."""

from __future__ import annotations

import subprocess
import sys

from helpers import ROOT, SPECS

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


def _run_light(args: list[str]) -> tuple[int, str, str, str]:
    """(exit code, stdout, stderr, heavy modules loaded) of ``soundact <args>`` run in a fresh interpreter."""
    code = (
        "import sys\n"
        "from soundact.cli import main\n"
        "try:\n"
        f"    rc = main({args!r})\n"
        "except SystemExit as exc:\n"
        "    rc = exc.code\n"
        f"print('LOADED=' + ','.join(m for m in {HEAVY!r} if m in sys.modules))\n"
        "sys.exit(rc or 0)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    body, _, loaded = out.stdout.rpartition("LOADED=")
    return out.returncode, body, out.stderr, loaded.strip()


def test_spec_validate_of_every_shipped_spec_with_the_profiles_imports_no_heavy_module():
    files = sorted(str(p.relative_to(ROOT)) for p in SPECS.glob("*.yaml"))
    plugin_specs = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "plugins" / "soundact-binaural" / "specs").glob("*.yaml"))
    assert len(files) >= 10 and plugin_specs
    rc, stdout, stderr, loaded = _run_light(["spec", "validate", *files, *plugin_specs, "--profile", "cpu",
                                             "--profile", "tiny"])
    assert rc == 0, stderr
    assert stdout.count("ok  ") == len(files) + len(plugin_specs)
    assert loaded == "", f"spec validate imported {loaded}"


def test_spec_validate_reports_a_bad_params_field_without_heavy_modules(tmp_path):
    bad = tmp_path / "bad.yaml"
    text = (SPECS / "ours.yaml").read_text()
    assert "down_dims" in text
    bad.write_text(text.replace("down_dims", "down_dimz", 1))
    rc, _, stderr, loaded = _run_light(["spec", "validate", str(bad)])
    assert rc == 1
    assert "down_dimz" in stderr and "down_dims" in stderr  # the unknown field and the closest known one
    assert loaded == ""


def test_spec_show_with_the_cpu_profile_imports_no_heavy_module():
    rc, stdout, stderr, loaded = _run_light(["spec", "show", "ours", "--profile", "cpu"])
    assert rc == 0, stderr
    assert "stem_width: 16" in stdout  # the profile's values, resolved
    assert loaded == "", f"spec show imported {loaded}"
