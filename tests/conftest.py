"""Fixtures shared by the tests; plain helpers live in helpers.py."""

from __future__ import annotations

import os

import pytest
import torch

# the machine has two cores; one thread per test process keeps runs predictable
torch.set_num_threads(int(os.environ.get("SOUNDACT_TEST_THREADS", "1")))


@pytest.fixture(autouse=True)
def _bf16_gemm_as_the_flags_say(monkeypatch):
    """Where the CPU's flags say bf16 is native, ``precision`` also times a bf16 GEMM (it may be withheld). Tests
    fake the flags both ways, so the timing must follow them: it is faked to "native" here, and
    tests/test_precision.py fakes it slow and runs the real one."""
    from soundact import precision

    monkeypatch.setattr(precision, "bf16_gemm_slowdown", lambda: 0.5)


@pytest.fixture
def fake_site(tmp_path, monkeypatch):
    """A folder on sys.path for fake distributions and their modules; registries re-scan around the test."""
    from soundact.registry import REGISTRIES

    site = tmp_path / "site"
    site.mkdir()
    monkeypatch.syspath_prepend(str(site))
    for reg in REGISTRIES.values():
        reg.refresh()
    yield site
    for reg in REGISTRIES.values():
        reg.refresh()
