"""Fixtures shared by the tests; plain helpers live in helpers.py."""

from __future__ import annotations

import os

# the suite runs on the CPU even on a machine with a GPU: training picks CUDA when it sees one, and its bit-for-bit
# resume checks hold on one CPU, not across CUDA's nondeterministic kernels (SOUNDACT_TEST_CUDA=1 keeps GPUs visible)
if os.environ.get("SOUNDACT_TEST_CUDA") != "1":
    os.environ["CUDA_VISIBLE_DEVICES"] = ""
# a fresh inductor cache per test session: kernels compiled in a run with other instruction-set caps (the AVX2
# stand-in's ATEN_CPU_CAPABILITY / ONEDNN_MAX_CPU_ISA) were taken from the cache and gave other numbers
if "TORCHINDUCTOR_CACHE_DIR" not in os.environ:
    import tempfile

    os.environ["TORCHINDUCTOR_CACHE_DIR"] = tempfile.mkdtemp(prefix="soundact-tests-inductor-")

import pytest  # noqa: E402
import torch  # noqa: E402

# the machine has two cores; one thread per test process keeps runs predictable
torch.set_num_threads(int(os.environ.get("SOUNDACT_TEST_THREADS", "1")))


@pytest.fixture(autouse=True)
def _bf16_gemm_as_the_flags_say(monkeypatch):
    """Where the CPU's flags say bf16 is native, ``precision`` also times a bf16 GEMM (it may be withheld). Tests
    fake the flags both ways, so the timing must follow them: it is faked to "native" here, and
    tests/train/test_precision.py fakes it slow and runs the real one."""
    from soundact import precision

    monkeypatch.setattr(precision, "bf16_gemm_slowdown", lambda: 0.5)


@pytest.fixture(autouse=True)
def _training_step_timing_faked(monkeypatch, tmp_path_factory):
    """``precision: auto`` also times the spec's training step where bf16 is native (train/auto_precision.py): a
    test must not depend on this machine's timing, so it is faked to "bf16 twice as fast" (what the flags say)
    and cached in a folder of the test's own. tests/train/test_auto_precision.py fakes it otherwise and runs it."""
    from soundact.train import auto_precision

    monkeypatch.setattr(auto_precision, "time_training_step", lambda spec, device, rounds=3: (1.0, 0.5))
    # a cache of each test's own: a timing one test fakes must not decide another's precision
    monkeypatch.setenv("SOUNDACT_CACHE_DIR", str(tmp_path_factory.mktemp("soundact-cache")))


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
