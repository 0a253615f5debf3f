"""soundact bench's pieces that can be checked without timing anything: the LeRobot probe's refusals, the config
it is handed, the floors' arithmetic."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import soundact.benchmark.report as report
from soundact.benchmark import lerobot_probe
from soundact.benchmark.floors import median
from soundact.benchmark.policy_bench import PartTiming
from soundact.specs import resolve_spec

PROBE = Path(report.__file__).with_name("lerobot_probe.py")


def _probe(config) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(PROBE), "--config", config], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("config, fragment", [
    ('{"nope": 1}', "nope"),
    ('{"horizon": "x"}', "horizon"),
    ("not json", "JSON"),
    ('{"device": "tpu"}', "device"),
    ('{"device": "cuda:x"}', "cuda:N"),
])
def test_the_probe_refuses_a_bad_config(config, fragment):
    out = _probe(config)
    assert out.returncode == 2, out.stderr
    assert fragment.lower() in out.stderr.lower()


def test_the_probe_says_when_lerobot_is_missing():
    pytest.importorskip("torch")
    try:
        import lerobot  # noqa: F401
        pytest.skip("lerobot is installed in this interpreter")
    except ImportError:
        pass
    out = _probe("{}")
    assert out.returncode == 3
    assert "lerobot" in out.stderr.lower()


def test_the_lerobot_config_mirrors_the_equivalent_spec():
    spec = resolve_spec(report.LEROBOT_EQUIVALENT, "equivalent")
    cfg = report.lerobot_config(spec, repeats=3, train_batch=64)
    assert cfg["image_size"] == 212 and cfg["down_dims"] == [256, 512, 1024]
    assert cfg["state_dim"] == cfg["action_dim"] == 7
    assert cfg["num_inference_steps"] == spec.head.params["num_inference_steps"] == 16
    assert cfg["device"] == "cpu"
    assert report.lerobot_config(spec, repeats=3, train_batch=64, device="cuda:1")["device"] == "cuda:1"
    json.dumps(cfg)  # it crosses a process boundary as JSON
    assert set(cfg) <= set(lerobot_probe.FIELDS)  # every key the bench sends is one the probe accepts


def test_floor_ratio_and_median():
    part = PartTiming("head", ms=30.0, gflop=1.0, weight_mb=100.0, floor_ms=10.0)
    assert part.ratio == pytest.approx(3.0)
    assert median([3.0, 1.0, 2.0]) == 2.0 and median([4.0, 1.0, 2.0, 3.0]) == 2.5


def test_a_compiled_head_row_compiles_at_its_precision_before_timing(monkeypatch):
    from helpers import TINY
    from soundact.benchmark import policy_bench
    from soundact.benchmark.floors import MachineFloors
    from soundact.heads import unet_head
    from soundact.policy import SoundActPolicy
    from soundact.specs import load_spec

    calls: list[tuple[str, str]] = []

    def compile_for_inference(self, device, precision=None):
        calls.append((str(device), precision))
        self.head._compiled_step = unet_head._planned_step  # "compiled": the eager step, for speed
        return 0.0

    monkeypatch.setattr(SoundActPolicy, "compile_for_inference", compile_for_inference)
    floors = MachineFloors(cpu="test", capability="DEFAULT", features="", native_bf16=False, bf16_reason="test",
                           threads=1, torch="x", fp32_gflops=100.0, bf16_gflops=1.0, read_gbps=10.0, copy_gbps=10.0)
    spec = load_spec("ours", "cpu", TINY)
    timing = policy_bench.bench_spec(spec, floors, precision="fp32", train_batch=None, repeats=1, compiled=True)
    assert calls == [("cpu", "fp32")]
    assert timing.precision == "fp32, compiled head" and not timing.train_batch
    assert {p.part for p in timing.parts} >= {"vision", "audio", "fusion", "chunk"}
    weights: list[str] = []
    monkeypatch.setattr(SoundActPolicy, "set_head_weights", lambda self, kind: weights.append(kind))
    timing = policy_bench.bench_spec(spec, floors, precision="fp32", train_batch=None, repeats=1,
                                     head_weights="int8", compiled=True)
    assert weights == ["int8"] and calls[-1] == ("cpu", "fp32")  # int8 asked for before compiling
    assert timing.precision == "fp32, compiled int8 head"


def test_the_interleaved_rounds_give_the_median_ratio_and_its_range():
    from soundact.benchmark.floors import MachineFloors

    rounds = report.Interleaved(ours={"bf16": [100.0, 120.0, 90.0], "fp32": [200.0, 210.0, 190.0]},
                                lerobot=[300.0, 240.0, 360.0])
    assert rounds.ratios("bf16") == pytest.approx([3.0, 2.0, 4.0])
    floors = MachineFloors(cpu="test", capability="DEFAULT", features="", native_bf16=True, bf16_reason="test",
                           threads=2, torch="x", fp32_gflops=100.0, bf16_gflops=200.0, read_gbps=10.0, copy_gbps=10.0)
    lerobot = {"lerobot_version": "0.4.4", "torch_version": "x", "chunk_ms_median": 300.0}
    md, rows = report.render(floors, [], [], lerobot, "", "soundact bench", 1.0, rounds)
    line = next(ln for ln in md.splitlines() if ln.startswith("| bf16 |") and "**" in ln)
    assert "| 100 | 300 | **3.00x** | 2.00x - 4.00x |" in line  # medians of the rounds, not of the pooled times
    fp32 = next(ln for ln in md.splitlines() if ln.startswith("| fp32 |") and "**" in ln)
    assert "**1.50x**" in fp32 and "1.14x - 1.89x" in fp32
    assert {r["precision"] for r in rows if r["part"] == "chunk speed-up, interleaved"} == {"bf16", "fp32"}


def test_the_probe_measures_only_the_chunk_when_asked():
    cfg = lerobot_probe.parse_config('{"train_batch": 0}')
    assert cfg["train_batch"] == 0


def test_the_floors_are_the_faster_measurement_and_every_floor_follows_them():
    from soundact.benchmark.floors import MachineFloors
    from soundact.benchmark.policy_bench import SpecTiming

    def floors(fp32, bf16, read):
        return MachineFloors(cpu="t", capability="x", native_bf16=True, bf16_reason="t", features="", threads=2,
                             torch="x", fp32_gflops=fp32, bf16_gflops=bf16, read_gbps=read, copy_gbps=read)

    slow, fast = floors(100.0, 400.0, 10.0), floors(200.0, 300.0, 20.0)
    best = slow.best_of(fast)
    assert (best.fp32_gflops, best.bf16_gflops, best.read_gbps) == (200.0, 400.0, 20.0)
    timing = SpecTiming("s", "bf16, compiled head", [
        PartTiming("vision", 10.0, gflop=4.0, weight_mb=10.0, floor_ms=0.0),   # compute bound: 4 GFLOP / 400
        PartTiming("head (2 steps)", 10.0, gflop=0.2, weight_mb=100.0, floor_ms=0.0),  # bytes: 100 MB / 20 GB/s
        PartTiming("head, one step", 5.0, gflop=0.1, weight_mb=50.0, floor_ms=0.0),
        PartTiming("chunk", 21.0, gflop=4.2, weight_mb=110.0, floor_ms=0.0),
    ], train_batch=8, compute_precision="bf16", train_gflop=80.0)
    timing.refloor(best)
    floors_ms = {p.part: p.floor_ms for p in timing.parts}
    assert floors_ms["vision"] == pytest.approx(10.0) and floors_ms["head (2 steps)"] == pytest.approx(5.0)
    assert floors_ms["head, one step"] == pytest.approx(2.5)
    assert floors_ms["chunk"] == pytest.approx(15.0)  # the sum of its parts' floors, not one max over its totals
    assert timing.train_floor_s == pytest.approx(0.2)


@pytest.mark.parametrize("device, fragment", [
    ("xpu", "cpu or cuda"),
    ("tpu", "not a device name"),
    ("not a device", "not a device name"),
    ("meta", "cpu or cuda"),
])
def test_the_bench_refuses_a_device_it_cannot_measure(device, fragment):
    with pytest.raises(ValueError, match=fragment):
        report.check_bench_device(device)
    assert report.check_bench_device("cpu").type == "cpu"


def test_the_bench_says_when_there_is_no_cuda(capsys):
    from soundact.cli import main

    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA device")
    assert main(["bench", "--device", "cuda", "--quick", "--out", "/nonexistent/never-written.md"]) == 2
    err = capsys.readouterr().err
    assert "--device cuda" in err and "no CUDA device" in err


def test_every_timed_call_waits_for_the_device_before_and_after(monkeypatch):
    from soundact.benchmark import floors

    events: list[str] = []
    monkeypatch.setattr(floors, "synchronizer", lambda device: lambda: events.append("sync"))
    times = floors.timed(lambda: events.append("call"), repeats=2, warmup=1, device="cuda")
    assert len(times) == 2
    # the warm-up's queued work is drained before the first timed call, each timed call's before its clock stops
    assert events == ["call", "sync", "call", "sync", "sync", "call", "sync"]


def test_a_device_report_names_the_device_and_its_host():
    from soundact.benchmark.floors import MachineFloors

    gpu = MachineFloors(cpu="NVIDIA H100 80GB HBM3", capability="CUDA sm_90", native_bf16=True, bf16_reason="t",
                        features="", threads=16, torch="x", fp32_gflops=5e4, bf16_gflops=7e5, read_gbps=3e3,
                        copy_gbps=3e3, device="cuda:0", host="AMD EPYC")
    md, _ = report.render(gpu, [], [], None, "not run", "soundact bench --device cuda", 1.0,
                          sim_note="Not run (`--no-sim`).")
    assert "| device | cuda:0: NVIDIA H100 80GB HBM3 (CUDA sm_90)" in md and "| host CPU | AMD EPYC |" in md
    assert "| CPU |" not in md
    assert "Not run (`--no-sim`)" in md  # no simulator rows: the section says why it is empty


def test_the_random_batch_lands_on_the_device_asked_for_with_its_shapes():
    from helpers import TINY
    from soundact.benchmark.policy_bench import random_batch
    from soundact.specs import load_spec

    spec = load_spec("ours", "cpu", TINY)
    here, there = random_batch(spec, 2, with_action=True), random_batch(spec, 2, with_action=True, device="meta")
    assert set(here) == set(there) and all(there[k].device.type == "meta" for k in there)
    assert all(there[k].shape == here[k].shape and there[k].dtype == here[k].dtype for k in here)


def test_floors_refuse_a_device_they_cannot_time():
    from soundact.benchmark.floors import measure_floors

    with pytest.raises(ValueError, match="CPU or a CUDA device"):
        measure_floors("meta")


def test_a_head_that_failed_to_compile_is_not_labelled_compiled(monkeypatch, caplog):
    from helpers import TINY
    from soundact.benchmark import policy_bench
    from soundact.benchmark.floors import MachineFloors
    from soundact.specs import load_spec

    def broken(*args, **kwargs):
        def step(*a, **k):
            raise RuntimeError("no C++ compiler")
        return step

    monkeypatch.setattr(torch, "compile", broken)
    floors = MachineFloors(cpu="test", capability="DEFAULT", features="", native_bf16=False, bf16_reason="test",
                           threads=1, torch="x", fp32_gflops=100.0, bf16_gflops=1.0, read_gbps=10.0, copy_gbps=10.0)
    timing = policy_bench.bench_spec(load_spec("ours", "cpu", TINY), floors, precision="fp32", train_batch=None,
                                     repeats=1, compiled=True)
    assert timing.precision == "fp32, compiled head (compiling failed: ran eagerly)"
    assert "failed" in caplog.text  # the head's own warning


def test_a_simulator_that_cannot_run_leaves_the_other_figures(monkeypatch, tmp_path):
    from soundact.benchmark import policy_bench

    def no_mujoco(steps=150):
        raise ImportError("No module named 'mujoco'")

    monkeypatch.setattr(report, "sim_speed", no_mujoco)
    monkeypatch.setattr(report, "measure_floors", lambda device="cpu": _floors())
    monkeypatch.setattr(report, "bench_spec", lambda spec, floors, **kw: policy_bench.SpecTiming(spec.name, "fp32"))
    monkeypatch.setattr(report, "head_step_timings", lambda specs, **kw: [])
    md = report.run_bench(tmp_path / "perf.md", quick=True, log=lambda *a: None)
    assert "Not run: ImportError: No module named 'mujoco'" in md
    assert (tmp_path / "perf.md").read_text() == md and (tmp_path / "perf.csv").exists()


def _floors():
    from soundact.benchmark.floors import MachineFloors

    return MachineFloors(cpu="t", capability="x", native_bf16=False, bf16_reason="t", features="", threads=2,
                         torch="x", fp32_gflops=100.0, bf16_gflops=1.0, read_gbps=10.0, copy_gbps=10.0)


def test_each_head_variant_changes_only_the_head():
    from soundact.benchmark.head_steps import with_head
    from soundact.specs import load_spec

    spec = load_spec("ours", "cpu")
    flow = with_head(spec, "flow", 2)
    assert flow.head.name == "flow_unet" and flow.head.params["num_inference_steps"] == 2
    assert flow.head.params["down_dims"] == spec.head.params["down_dims"]
    dpm = with_head(spec, "dpm_solver", 4)
    assert (dpm.head.name, dpm.head.params["scheduler"], dpm.head.params["num_inference_steps"]) == \
        ("diffusion_unet", "dpm_solver", 4)
    for variant in (flow, dpm):
        assert variant.audio_encoder == spec.audio_encoder and variant.vision_encoder == spec.vision_encoder
        assert variant.fusion == spec.fusion and variant.observation == spec.observation


def test_the_heads_section_gives_each_row_its_ratio_to_ddim_16_and_to_lerobot():
    from soundact.benchmark.head_steps import HeadTiming

    eq = report.LEROBOT_EQUIVALENT["name"]
    heads = [HeadTiming("ours@cpu", "fp32", "ddim", 16, 120.0, 100.0), HeadTiming("ours@cpu", "fp32", "flow", 1, 30.0, 8.0),
             HeadTiming(eq, "fp32", "ddim", 16, 400.0, 300.0), HeadTiming(eq, "fp32", "flow", 2, 100.0, 40.0)]
    md, rows = report.render(_floors(), [], [], {"lerobot_version": "0.4.4", "torch_version": "x",
                                                 "chunk_ms_median": 500.0}, "", "soundact bench", 1.0, heads=heads)
    flow = next(ln for ln in md.splitlines() if ln.startswith("| ours@cpu | fp32 | flow | 1 |"))
    assert "| 30.0 | 8.0 | 4.00x | n/a |" in flow
    eq_flow = next(ln for ln in md.splitlines() if ln.startswith(f"| {eq} | fp32 | flow | 2 |"))
    assert "| 4.00x | 5.00x |" in eq_flow
    assert [r["part"] for r in rows if r["section"] == "heads"] == ["ddim 16", "flow 1", "ddim 16", "flow 2"]


def test_head_step_timings_times_every_variant_at_every_precision(monkeypatch):
    from helpers import tiny_spec
    from soundact.benchmark import head_steps

    monkeypatch.setattr(head_steps, "precisions_to_run", lambda spec, device="cpu": ["fp32"])
    out = head_steps.head_step_timings([tiny_spec("ours")], rounds=1, log=lambda *a: None)
    assert [(t.sampler, t.steps) for t in out] == list(head_steps.VARIANTS)
    assert all(0 < t.head_ms < t.chunk_ms for t in out)


def test_the_heads_section_times_policies_laid_out_as_load_policy_lays_them(monkeypatch):
    """Its figures are for the policies evaluation runs: each variant goes through prepare_for_inference."""
    import soundact.benchmark.head_steps as head_steps
    from helpers import tiny_spec

    prepared = []
    monkeypatch.setattr(head_steps, "VARIANTS", (("flow", 1), ("ddim", 2)))
    monkeypatch.setattr(head_steps, "precisions_to_run", lambda spec, device: ["fp32"])
    monkeypatch.setattr(head_steps, "prepare_for_inference", lambda policy, device: prepared.append(policy))
    rows = head_steps.head_step_timings([tiny_spec("ours")], rounds=1, log=lambda *a: None)
    assert len(prepared) == 2 and len({id(p) for p in prepared}) == 2
    assert [(r.sampler, r.steps) for r in rows] == [("flow", 1), ("ddim", 2)]
