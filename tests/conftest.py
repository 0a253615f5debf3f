"""Fixtures shared by the tests; plain helpers live in helpers.py."""

from __future__ import annotations

import os

import pytest
import torch

# the machine has two cores; one thread per test process keeps runs predictable
torch.set_num_threads(int(os.environ.get("SOUNDACT_TEST_THREADS", "1")))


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
