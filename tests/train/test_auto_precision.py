"""``precision: auto`` for training on a CPU: bf16 only where the spec's own step times faster by more than the noise
(faked timings), the flag rule elsewhere, a cache per CPU and spec shape, a resume that keeps the run's choice, and
the real timing on a tiny spec (with and without an audio memory)."""

from __future__ import annotations

import json

import pytest
import torch

from helpers import synthetic_store, tiny_spec, train_until
from soundact.precision import PrecisionChoice
from soundact.specs import load_spec
from soundact.train import auto_precision
from soundact.train.auto_precision import NOISE, saved_precision, shape_key, time_training_step, timed_choice
from soundact.train.trainer import train

NATIVE = PrecisionChoice("auto", "bf16", "the CPU has native bf16 (faked)")


class Timer:
    def __init__(self, fp32_s, bf16_s):
        self.result, self.calls = (fp32_s, bf16_s), 0

    def __call__(self, spec, device):
        self.calls += 1
        return self.result


@pytest.mark.parametrize("fp32_s, bf16_s, expected", [
    (1.0, 0.5, "bf16"),  # twice as fast
    (1.0, 1.0 - 2 * NOISE, "bf16"),
    (1.0, 1.0 - NOISE / 2, "fp32"),  # faster, but within the noise: fp32, the same numbers everywhere
    (0.8, 1.0, "fp32"),  # the AMD EPYC case: native bf16 flags, a slower step
])
def test_auto_takes_bf16_only_where_the_step_is_faster_beyond_the_noise(tmp_path, fp32_s, bf16_s, expected):
    choice = timed_choice(tiny_spec("ours"), "cpu", NATIVE, timer=Timer(fp32_s, bf16_s), use_cache=False)
    assert choice.precision == expected and choice.requested == "auto"
    assert f"fp32 {1e3 * fp32_s:.0f} ms, bf16 {1e3 * bf16_s:.0f} ms" in choice.reason


@pytest.mark.parametrize("flag, device", [
    (PrecisionChoice("auto", "fp32", "emulated (faked)"), "cpu"),  # bf16 not native: nothing to time
    (PrecisionChoice("bf16", "bf16", "asked for"), "cpu"),  # explicit: the user's word
    (PrecisionChoice("fp32", "fp32", "asked for"), "cpu"),
    (NATIVE, "cuda"),  # a GPU with bf16 tensor cores: the flag rule
])
def test_the_flag_rule_stands_where_there_is_nothing_to_decide(flag, device):
    timer = Timer(0.1, 1.0)
    assert timed_choice(tiny_spec("ours"), device, flag, timer=timer) is flag and timer.calls == 0


def test_a_timing_is_cached_per_spec_shape_and_cpu(tmp_path, monkeypatch):
    monkeypatch.setenv("SOUNDACT_CACHE_DIR", str(tmp_path))
    spec = tiny_spec("ours")
    timer = Timer(0.8, 1.0)
    first = timed_choice(spec, "cpu", NATIVE, timer=timer)
    again = timed_choice(spec.model_copy(update={"name": "renamed"}), "cpu", NATIVE, timer=timer)
    assert timer.calls == 1 and first.precision == again.precision == "fp32" and "cached" in again.reason
    cache = json.loads((tmp_path / "precision.json").read_text())
    assert cache[shape_key(spec)]["fp32_s"] == 0.8
    bigger = tiny_spec("ours", batch_size=8)  # another shape: timed again
    assert shape_key(bigger) != shape_key(spec)
    timed_choice(bigger, "cpu", NATIVE, timer=timer)
    assert timer.calls == 2
    (tmp_path / "precision.json").write_text("{not json")  # a broken cache is timed again, not an error
    assert timed_choice(spec, "cpu", NATIVE, timer=timer).precision == "fp32" and timer.calls == 3


def test_a_timing_that_fails_keeps_the_flag_choice(caplog):
    def broken(spec, device):
        raise RuntimeError("no such op")

    assert timed_choice(tiny_spec("ours"), "cpu", NATIVE, timer=broken, use_cache=False) is NATIVE
    assert "timing the training step failed (RuntimeError: no such op); keeping bf16" in caplog.text


def test_training_records_the_timed_choice_and_a_resume_keeps_it(tmp_path, monkeypatch):
    from soundact.train import trainer

    monkeypatch.setattr(trainer, "choose_precision", lambda requested, device: NATIVE)
    monkeypatch.setattr(auto_precision, "time_training_step", lambda spec, device, rounds=3: (0.8, 1.0))
    data = tmp_path / "d.zarr"
    synthetic_store(data)
    spec = tiny_spec("ours", precision="auto")
    train_until(spec, data, tmp_path / "run", max_steps=4, stop_after=2)
    assert saved_precision(tmp_path / "run" / "spec.yaml") == "fp32"  # timed slower in bf16: fp32
    # the same run resumed where a new timing would say bf16: it keeps fp32, which its checkpoint was trained in
    monkeypatch.setattr(auto_precision, "time_training_step", lambda spec, device, rounds=3: (1.0, 0.1))
    monkeypatch.setenv("SOUNDACT_CACHE_DIR", str(tmp_path / "empty-cache"))
    train(spec, data, tmp_path / "run", max_steps=4, progress=False)
    assert saved_precision(tmp_path / "run" / "spec.yaml") == "fp32"


@pytest.mark.parametrize("name", ["ours", "memory/ours+bearing_latch"])
def test_the_real_timing_runs_both_precisions_of_the_spec_s_step(name):
    from helpers import SPECS, TINY

    spec = load_spec(SPECS / f"{name}.yaml", "cpu", TINY, {"training": {"batch_size": 2}})
    fp32_s, bf16_s = time_training_step(spec, torch.device("cpu"), rounds=1)
    assert 0 < fp32_s < 60 and 0 < bf16_s < 60
