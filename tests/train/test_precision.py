"""precision: auto picks bf16 only where the hardware runs it natively; the choice is recorded with the run."""

from __future__ import annotations

import logging

import pytest
import yaml

from helpers import synthetic_store, tiny_spec
from soundact import precision as prec
from soundact.specs import load_spec
from soundact.train.trainer import train

AMX = {"avx2": True, "avx512": True, "amx_tile": True, "amx_bf16": True}
AVX512_BF16 = {"avx2": True, "avx512": True, "avx512_bf16": True}
AVX2_ONLY = {"avx2": True, "avx512": False, "avx512_bf16": False, "amx_tile": False, "amx_bf16": False}


@pytest.fixture(autouse=True)
def _no_instruction_set_caps(monkeypatch):
    """These tests fake the CPU's flags; a cap set in the environment (the AVX2 stand-in runs the suite under
    ONEDNN_MAX_CPU_ISA=AVX2) would overrule them. Tests of the caps set their own."""
    from soundact.benchmark.floors import ISA_CAP_VARIABLES

    for name in (*ISA_CAP_VARIABLES, "DNNL_MAX_CPU_ISA"):
        monkeypatch.delenv(name, raising=False)


@pytest.mark.parametrize("features, expected", [(AMX, "bf16"), (AVX512_BF16, "bf16"), (AVX2_ONLY, "fp32"), ({}, "fp32")])
def test_auto_follows_the_cpu_capability(features, expected):
    choice = prec.choose_precision("auto", "cpu", features=features)
    assert choice.precision == expected
    assert choice.requested == "auto"
    assert choice.reason  # the printed line says why


def test_explicit_fp32_is_kept_even_where_bf16_is_native():
    assert prec.choose_precision("fp32", "cpu", features=AMX).precision == "fp32"


def test_explicit_bf16_on_an_emulating_cpu_is_honoured_and_warned_once(caplog):
    prec._warned.clear()
    with caplog.at_level(logging.WARNING, logger="soundact.precision"):
        first = prec.choose_precision("bf16", "cpu", features=AVX2_ONLY)
        prec.choose_precision("bf16", "cpu", features=AVX2_ONLY)
    assert first.precision == "bf16"
    warnings = [r for r in caplog.records if "emulated" in r.getMessage()]
    assert len(warnings) == 1


def test_explicit_bf16_on_a_native_cpu_does_not_warn(caplog):
    prec._warned.clear()
    with caplog.at_level(logging.WARNING, logger="soundact.precision"):
        assert prec.choose_precision("bf16", "cpu", features=AMX).bf16
    assert not caplog.records


def test_unknown_request_is_an_error():
    with pytest.raises(ValueError, match="precision must be one of"):
        prec.choose_precision("fp16", "cpu")


@pytest.mark.parametrize("trained, features, expected", [
    ("fp32", AMX, "fp32"),        # an fp32 policy stays fp32
    ("bf16", AVX2_ONLY, "fp32"),  # a bf16 checkpoint from an AMX machine is not run emulated
    ("bf16", AMX, "bf16"),
    ("auto", AMX, "bf16"),
])
def test_inference_precision(monkeypatch, trained, features, expected):
    monkeypatch.setattr(prec, "cpu_features", lambda: features)
    assert prec.inference_precision(trained, "cpu").precision == expected


def test_inference_override_wins(monkeypatch):
    monkeypatch.setattr(prec, "cpu_features", lambda: AMX)
    assert prec.inference_precision("auto", "cpu", override="fp32").precision == "fp32"


def test_the_shipped_cpu_profile_asks_for_auto():
    assert tiny_spec("ours", precision="auto").training.precision == "auto"
    from helpers import CPU_PROFILE
    assert yaml.safe_load(CPU_PROFILE.read_text())["training"]["precision"] == "auto"


@pytest.mark.parametrize("features, expected", [(AVX2_ONLY, "fp32"), (AMX, "bf16")])
def test_training_records_the_resolved_choice(monkeypatch, tmp_path, features, expected):
    monkeypatch.setattr(prec, "cpu_features", lambda: features)
    data = tmp_path / "episodes.zarr"
    synthetic_store(data, episodes=2, steps=8)
    # 1 s of audio, not the tiny profile's 0.5 s: there the audio ResNet's last stage has an output width of 1, and
    # torch 2.14.1's oneDNN bf16 convolution intermittently returns NaN for that shape (seen on an AMX Xeon; the
    # same convolution with width >= 2, or in fp32, never did in thousands of tries)
    spec = load_spec(tiny_spec("ours", precision="auto"), "observation.audio_seconds=1.0")
    train(spec, data, tmp_path / "run", max_steps=1, progress=False)
    saved = yaml.safe_load((tmp_path / "run" / "spec.yaml").read_text())
    assert saved["training"]["precision"] == expected


def test_a_slow_bf16_gemm_overrules_the_flags(monkeypatch):
    monkeypatch.setattr(prec, "cpu_features", lambda: AMX)
    monkeypatch.setattr(prec, "bf16_gemm_slowdown", lambda: 60.0)
    choice = prec.choose_precision("auto", "cpu")
    assert choice.precision == "fp32"
    assert "60x slower" in choice.reason and "amx_bf16" in choice.reason


def test_faked_flags_are_not_second_guessed_by_the_timing(monkeypatch):
    monkeypatch.setattr(prec, "bf16_gemm_slowdown", lambda: 60.0)  # only the real flags are checked by a timing
    assert prec.choose_precision("auto", "cpu", features=AMX).precision == "bf16"


@pytest.mark.parametrize("cap, native", [("AVX2", False), ("avx512_core_vnni", False), ("AVX512_CORE_BF16", True),
                                         ("AVX512_CORE_AMX", True), ("ALL", True), ("", True), ("bogus", True)])
def test_a_onednn_isa_cap_turns_bf16_off(monkeypatch, cap, native):
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", cap)
    choice = prec.choose_precision("auto", "cpu", features=AMX)
    assert choice.bf16 is native
    if not native:
        assert f"ONEDNN_MAX_CPU_ISA={cap}" in choice.reason


@pytest.mark.parametrize("cap, native", [("AVX2", False), ("AVX512_CORE_VNNI", True), ("", True)])
def test_a_onednn_isa_cap_turns_int8_gemm_off(monkeypatch, cap, native):
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", cap)
    ok, why = prec.native_int8_gemm({"avx512_vnni": True, "amx_int8": True})
    assert ok is native
    assert ("keeps oneDNN from it" in why) is not native


def test_the_real_gemm_timing_is_a_ratio():
    ratio = prec._time_gemms(size=(16, 32, 32), repeats=1)
    assert 0 < ratio < float("inf")
