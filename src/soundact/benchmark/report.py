"""``soundact bench``: one run, one table: the machine's floors, three specs' chunk latency and training
throughput beside their floors, the chunk with each head and step count, the simulator's speed, and (with
``--lerobot PYTHON``) LeRobot's DiffusionPolicy at the same architecture, run from its own environment in the same
invocation so the ratio is side by side.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import date
from pathlib import Path

import torch

from ..precision import native_int8_gemm
from ..specs import PolicySpec, load_spec, resolve_spec
from .floors import MachineFloors, measure_floors, median
from .head_steps import HeadTiming, head_step_timings, reference_of
from .policy_bench import SpecTiming, bench_spec, precisions_to_run

# LeRobot 0.4.4's DiffusionPolicy as the side by side runs it: ResNet-18 (GroupNorm) at 212 px, 2 observation steps,
# UNet 256/512/1024 kernel 5 groups 8, DDIM with 16 inference steps, 7-d state and action, no audio.
LEROBOT_EQUIVALENT = {
    "name": "lerobot_dp_equivalent",
    "description": "the architecture of LeRobot's DiffusionPolicy as measured side by side",
    "width": 512,
    "observation": {"n_obs_steps": 2, "image_size": 212, "state_dim": 7},
    "action": {"dim": 7, "horizon": 16, "n_action_steps": 8},
    "vision_encoder": {"name": "resnet18", "params": {}},
    "fusion": {"name": "concat", "params": {}},
    "head": {"name": "diffusion_unet", "params": {"down_dims": [256, 512, 1024], "kernel_size": 5, "n_groups": 8,
                                                 "num_train_timesteps": 100, "num_inference_steps": 16}},
    "training": {"batch_size": 64},
}


def lerobot_config(spec: PolicySpec, repeats: int, train_batch: int, device: str = "cpu") -> dict:
    o, a, h = spec.observation, spec.action, spec.head.params
    return {"device": str(torch.device(device)),
            "image_size": o.image_size, "n_obs_steps": o.n_obs_steps, "state_dim": o.state_dim, "action_dim": a.dim,
            "horizon": a.horizon, "n_action_steps": a.n_action_steps, "down_dims": h["down_dims"],
            "kernel_size": h["kernel_size"], "n_groups": h["n_groups"],
            "num_inference_steps": h["num_inference_steps"], "num_train_timesteps": h["num_train_timesteps"],
            "train_batch": train_batch, "repeats": repeats, "warmup": 1, "threads": torch.get_num_threads()}


def run_lerobot(python: str, config: dict, timeout_s: float = 1800) -> dict:
    """LeRobot's side, in its own interpreter (it pins an older torch than ours), after ours has finished."""
    probe = Path(__file__).with_name("lerobot_probe.py")
    proc = subprocess.run([python, str(probe), "--config", json.dumps(config)], capture_output=True, text=True,
                          timeout=timeout_s)
    if proc.returncode != 0:
        raise RuntimeError(f"the LeRobot probe failed (exit {proc.returncode}): {proc.stderr.strip()[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


@dataclass
class Interleaved:
    """Chunk times taken in turn with LeRobot's: ``ours[label][r]`` and ``lerobot[r]`` are round ``r``'s medians."""

    ours: dict[str, list[float]]
    lerobot: list[float]

    def ratios(self, label: str) -> list[float]:
        return [lr / o for o, lr in zip(self.ours[label], self.lerobot)]


def interleaved_chunks(spec: PolicySpec, python: str, rounds: int, repeats: int, log=print,
                       device: str | torch.device = "cpu") -> Interleaved:
    """Our chunk in each variant of the equivalent spec, then LeRobot's (chunk only), in turn, ``rounds`` times.

    A virtual machine's speed can drift by tens of percent within minutes, so a ratio of two figures taken minutes
    apart says little; within a round, ours and LeRobot's are less than a minute apart, and the table reports the
    median of the rounds' ratios with their range."""
    import copy

    from ..accel import prepare_for_inference
    from ..policy import SoundActPolicy
    from .floors import timed
    from .policy_bench import autocast_for, fitted_policy, random_batch

    device = torch.device(device)
    cpu = device.type == "cpu"
    base = fitted_policy(spec, device).eval()
    prepare_for_inference(base, device)
    obs = random_batch(spec, 1, device=device)
    chosen = precisions_to_run(spec, device)
    variants: dict[str, tuple[SoundActPolicy, str, str]] = {p: (base, p, "auto") for p in chosen}
    if cpu:  # the int8 copies are a CPU path
        variants["fp32, int8 head"] = (base, "fp32", "int8")
    compiled = copy.deepcopy(base)
    compiled.compile_for_inference(device, chosen[0])
    variants[f"{chosen[0]}, compiled head"] = (compiled, chosen[0], "auto")
    if cpu and native_int8_gemm()[0]:  # int8 copies inside the graph need oneDNN's int8 GEMM
        compiled8 = copy.deepcopy(base)
        compiled8.set_head_weights("int8")
        compiled8.compile_for_inference(device, chosen[0])
        variants[f"{chosen[0]}, compiled int8 head"] = (compiled8, chosen[0], "int8")
    config = lerobot_config(spec, repeats, train_batch=0, device=str(device))
    out = Interleaved({label: [] for label in variants}, [])
    for r in range(rounds):
        log(f"side by side with LeRobot, round {r + 1} of {rounds} ...")
        for label, (policy, precision, weights) in variants.items():
            policy.set_head_weights(weights)

            def chunk(policy=policy, precision=precision):
                with torch.no_grad(), autocast_for(precision, device):
                    return policy.predict_action_chunk(obs)

            chunk()
            out.ours[label].append(1e3 * median(timed(chunk, repeats, device=device)))
        out.lerobot.append(float(run_lerobot(python, config)["chunk_ms_median"]))
    base.set_head_weights("auto")
    return out


def sim_speed(steps: int = 150) -> list[tuple[str, float]]:
    from ..sim.bench import measure

    rows = []
    for label, kwargs in (("full, 64 px (the CPU profile's size)", {"image_size": 64}),
                          ("full, 224 px (the paper's size)", {})):
        rows.append((label, measure(kwargs, "in_distribution", steps, resets=1)["steps_per_s"]))
    return rows


def _fmt(x: float, digits: int = 1) -> str:
    return "n/a" if x != x else f"{x:.{digits}f}"


def render(floors: MachineFloors, timings: list[SpecTiming], sims: list[tuple[str, float]],
           lerobot: dict | None, lerobot_note: str, command: str, seconds: float,
           interleaved: Interleaved | None = None,
           measured: tuple[MachineFloors, MachineFloors] | None = None,
           sim_note: str = "Not run.", heads: list[HeadTiming] | None = None) -> tuple[str, list[dict]]:
    """docs/performance.md's text and performance.csv's rows, one section after another."""
    lines = _machine_section(floors, command, seconds, measured)
    csv_rows: list[dict] = []
    for section in (_chunk_section(timings), _train_section(timings), _lerobot_section(timings, lerobot, lerobot_note),
                    _interleaved_section(interleaved), _heads_section(heads or [], lerobot), _sim_section(sims, sim_note)):
        lines += section[0]
        csv_rows += section[1]
    return "\n".join(lines) + "\n", csv_rows


def _machine_section(f: MachineFloors, command: str, seconds: float,
                     measured: tuple[MachineFloors, MachineFloors] | None) -> list[str]:
    start, end = measured if measured is not None else (f, f)

    def seen(attr: str, digits: int = 0) -> str:
        a, b = getattr(start, attr), getattr(end, attr)
        return f"{getattr(f, attr):.{digits}f}" + (f" (start {a:.{digits}f}, end {b:.{digits}f})" if measured else "")

    return [
        "# Performance",
        "",
        f"Written by `{command}` on {date.today().isoformat()} in {seconds:.0f} s. Every figure below was measured in "
        "that one run, one job at a time; medians over repeats after a warm-up; random weights. Compare figures "
        "with each other and with their floors, not with other machines.",
        "",
        "## This machine",
        "",
        "| | |",
        "| --- | --- |",
        *([f"| CPU | {f.cpu} ({f.capability}; flags {f.features or 'none of avx2/avx512/amx'}) |"] if f.device == "cpu"
          else [f"| device | {f.device}: {f.cpu} ({f.capability}); every figure below ran on it |",
                f"| host CPU | {f.host} |", f"| fp32 | {f.features} |"]),
        f"| bf16 | {'native' if f.native_bf16 else 'emulated'}: {f.bf16_reason} |",
        f"| threads | {f.threads} (torch {f.torch}) |",
        f"| fp32 GEMM | {seen('fp32_gflops')} GFLOP/s |",
        f"| bf16 GEMM | {seen('bf16_gflops')} GFLOP/s |",
        f"| memory read | {seen('read_gbps', 1)} GB/s |",
        f"| memory copy | {seen('copy_gbps', 1)} GB/s |",
        "",
        "Each rate was measured at the start and at the end of the run; the floors use the faster of the two, so a "
        "slow moment of the machine never makes a ratio to its floor look better.",
        "",
    ]


def _chunk_section(timings: list[SpecTiming]) -> tuple[list[str], list[dict]]:
    lines = [
        "## Action chunk at batch 1, by part",
        "",
        "Floor = max(FLOPs / the GEMM rate of the precision used, weight bytes / read bandwidth); the head reads its "
        "UNet weights once per denoising step (its FiLM projections once per chunk; in bf16 rows on a native-bf16 CPU its "
        "large convolutions read their bf16 copies, 2 bytes a weight; in int8-head rows their int8 copies, 1 byte; in "
        "compiled rows every layer reads its copy, and in compiled-int8 rows the layers under the packing line read "
        "bf16 copies). Ratio = measured / floor.",
        "",
        "| spec | precision | part | ms | GFLOP | weights read (MB) | floor ms | x floor |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    csv_rows: list[dict] = []
    for t in timings:
        for p in t.parts:
            lines.append(f"| {t.spec} | {t.precision} | {p.part} | {p.ms:.1f} | {p.gflop:.2f} | {p.weight_mb:.0f} | "
                         f"{p.floor_ms:.1f} | {_fmt(p.ratio, 2)} |")
            csv_rows.append({"section": "chunk", "spec": t.spec, "precision": t.precision, "part": p.part,
                             "value": round(p.ms, 3), "unit": "ms", "floor": round(p.floor_ms, 3)})
    return lines, csv_rows


def _train_section(timings: list[SpecTiming]) -> tuple[list[str], list[dict]]:
    csv_rows: list[dict] = []
    lines = ["", "## Training throughput", "",
              "One optimizer step: forward loss, backward, gradient clipping, AdamW, EMA. Floor = 3 x forward FLOPs / "
              "the GEMM rate.", "",
              "| spec | precision | batch | s / step | samples / s | floor s / step | x floor |",
              "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    for t in timings:
        if not t.train_batch:
            continue
        lines.append(f"| {t.spec} | {t.precision} | {t.train_batch} | {t.train_step_s:.3f} | "
                     f"{t.train_samples_per_s:.1f} | {t.train_floor_s:.3f} | {_fmt(t.train_step_s / t.train_floor_s, 2)} |")
        csv_rows.append({"section": "train", "spec": t.spec, "precision": t.precision, "part": f"batch {t.train_batch}",
                         "value": round(t.train_samples_per_s, 3), "unit": "samples/s",
                         "floor": round(t.train_batch / t.train_floor_s, 3)})
    return lines, csv_rows


def _lerobot_section(timings: list[SpecTiming], lerobot: dict | None, lerobot_note: str) -> tuple[list[str], list[dict]]:
    csv_rows: list[dict] = []
    lines = ["", "## Side by side with LeRobot", ""]
    equiv = [t for t in timings if t.spec == LEROBOT_EQUIVALENT["name"]]
    if lerobot is None:
        lines.append(f"Not run: {lerobot_note}")
    else:
        lines += [f"LeRobot {lerobot.get('lerobot_version')} (torch {lerobot.get('torch_version')}), its "
                  "DiffusionPolicy built at the architecture of `lerobot_dp_equivalent`, run from its own environment "
                  "right after ours in this invocation. Speed-up = LeRobot's time / ours.", "",
                  "| figure | precision (ours) | ours | LeRobot (fp32) | speed-up |", "| --- | --- | ---: | ---: | ---: |"]
        for t in equiv:
            chunk = next(p.ms for p in t.parts if p.part == "chunk")
            lr_chunk = float(lerobot["chunk_ms_median"])
            lines.append(f"| chunk at batch 1 (ms) | {t.precision} | {chunk:.0f} | {lr_chunk:.0f} | {lr_chunk / chunk:.2f}x |")
            csv_rows.append({"section": "lerobot", "spec": t.spec, "precision": t.precision, "part": "chunk speed-up",
                             "value": round(lr_chunk / chunk, 3), "unit": "x", "floor": ""})
            if t.train_batch:
                lr_sps = float(lerobot["train_samples_per_s"])
                lines.append(f"| training samples/s at batch {t.train_batch} | {t.precision} | "
                             f"{t.train_samples_per_s:.1f} | {lr_sps:.1f} | {t.train_samples_per_s / lr_sps:.2f}x |")
                csv_rows.append({"section": "lerobot", "spec": t.spec, "precision": t.precision,
                                 "part": "train speed-up", "value": round(t.train_samples_per_s / lr_sps, 3),
                                 "unit": "x", "floor": ""})
    return lines, csv_rows


def _interleaved_section(interleaved: Interleaved | None) -> tuple[list[str], list[dict]]:
    lines: list[str] = []
    csv_rows: list[dict] = []
    if interleaved is None or not interleaved.lerobot:
        return lines, csv_rows
    n = len(interleaved.lerobot)
    lines += ["", f"Chunk at batch 1 taken in turn: in each of {n} rounds, every variant of ours (medians of the "
              "repeats), then LeRobot's (a fresh probe, chunk only), less than a minute apart. The speed-up is the "
              "median of the rounds' ratios, with their range; it is the figure to compare with LeRobot, since "
              "the machine's speed drifts between the table above and the probe's run.", "",
              "| precision (ours) | ours ms | LeRobot ms | speed-up | range over rounds |",
              "| --- | ---: | ---: | ---: | --- |"]
    lr_ms = median(interleaved.lerobot)
    for label, times in interleaved.ours.items():
        ratios = interleaved.ratios(label)
        mid, ours_ms = median(ratios), median(times)
        lines.append(f"| {label} | {ours_ms:.0f} | {lr_ms:.0f} | **{mid:.2f}x** | {min(ratios):.2f}x - "
                     f"{max(ratios):.2f}x |")
        csv_rows.append({"section": "lerobot", "spec": LEROBOT_EQUIVALENT["name"], "precision": label,
                         "part": "chunk speed-up, interleaved", "value": round(mid, 3), "unit": "x", "floor": ""})
    return lines, csv_rows


def _heads_section(heads: list[HeadTiming], lerobot: dict | None) -> tuple[list[str], list[dict]]:
    csv_rows: list[dict] = []
    if not heads:
        return [], csv_rows
    lr_chunk = float(lerobot["chunk_ms_median"]) if lerobot else float("nan")
    lines = ["", "## The chunk with each head and step count", "",
             "Each spec with only its head changed: DDIM 16 (the paper's sampler), DPM-Solver++ 4, and the flow head at "
             "1, 2 and 4 Euler steps; batch 1, random weights, medians of rounds that take every variant in turn. "
             "Speed-up = DDIM 16's chunk (same spec and precision) / this row's"
             + ("; against LeRobot = LeRobot's DiffusionPolicy chunk (fp32, DDIM 16, above) / this row's, for the "
                "spec of its architecture." if lerobot else "."), "",
             "| spec | precision | head | evaluations | chunk ms | head ms | speed-up | against LeRobot |",
             "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    for t in heads:
        ref = reference_of(heads, t)
        vs_lr = lr_chunk / t.chunk_ms if t.spec == LEROBOT_EQUIVALENT["name"] else float("nan")
        lines.append(f"| {t.spec} | {t.precision} | {t.sampler} | {t.steps} | {t.chunk_ms:.1f} | {t.head_ms:.1f} | "
                     f"{ref.chunk_ms / t.chunk_ms:.2f}x | {_fmt(vs_lr, 2)}{'x' if vs_lr == vs_lr else ''} |")
        csv_rows.append({"section": "heads", "spec": t.spec, "precision": t.precision,
                         "part": f"{t.sampler} {t.steps}", "value": round(t.chunk_ms, 3), "unit": "ms", "floor": ""})
    return lines, csv_rows


def _sim_section(sims: list[tuple[str, float]], sim_note: str) -> tuple[list[str], list[dict]]:
    csv_rows: list[dict] = []
    lines = ["", "## Simulator", ""]
    if not sims:
        lines.append(sim_note)
    else:
        lines += ["| configuration | steps/s | x real time (20 steps/s) |", "| --- | ---: | ---: |"]
    for label, sps in sims:
        lines.append(f"| {label} | {sps:.0f} | {sps / 20:.1f} |")
        csv_rows.append({"section": "sim", "spec": "", "precision": "", "part": label, "value": round(sps, 1),
                         "unit": "steps/s", "floor": ""})
    return lines, csv_rows


def check_bench_device(device: str) -> torch.device:
    """``--device`` as a torch device, or a ValueError saying why this machine cannot bench on it."""
    from ..train.trainer import training_device

    try:
        kind = torch.device(device).type
    except RuntimeError as exc:
        raise ValueError(f"--device: {device!r} is not a device name (expected cpu, cuda or cuda:N)") from exc
    if kind not in ("cpu", "cuda"):
        raise ValueError(f"--device: soundact bench measures on cpu or cuda, got {device!r}")
    return training_device(device, local_rank=0, distributed=False)  # the checks training makes, one place


def run_bench(out_md: str | Path = "docs/performance.md", out_csv: str | Path | None = None, *,
              lerobot_python: str | None = None, repeats: int = 5, paper_train_batch: int | None = None,
              quick: bool = False, rounds: int = 3, device: str = "cpu", simulator: bool = True, log=print) -> str:
    """Everything in one process; the LeRobot probe (if asked) runs last, alone. ``paper_train_batch`` defaults to
    8 on a CPU (the paper spec's 64 takes minutes a step there) and to the spec's own batch on a GPU."""
    dev = check_bench_device(device)
    t0 = time.time()
    log(f"measuring the floors of {dev} ...")
    floors = measure_floors(dev)
    timings = _spec_timings(dev, floors, repeats=repeats, paper_train_batch=paper_train_batch, quick=quick, log=log)
    sims: list[tuple[str, float]] = []
    sim_note = "Not run (`--no-sim`)."
    if simulator:
        log("simulator ...")
        try:
            sims = sim_speed(60 if quick else 150)
        except (ImportError, RuntimeError, OSError) as exc:  # no MuJoCo, no EGL: the other figures still count
            sim_note = f"Not run: {type(exc).__name__}: {exc}"
            log(f"the simulator could not run ({type(exc).__name__}: {exc}); the report is written without it")
    heads = head_step_timings(_head_specs(quick), rounds=2 if quick else max(rounds, 3), device=dev, log=log)
    log("the machine's floors again ...")
    at_start, at_end = floors, measure_floors(dev)
    floors = at_start.best_of(at_end)  # the floors are the machine at its fastest in this run
    for t in timings:
        t.refloor(floors)
    interleaved: Interleaved | None = None
    lerobot, note = None, "pass `--lerobot PYTHON` (an interpreter with lerobot 0.4.4 installed; see docs/performance-lerobot.md)."
    if lerobot_python:
        equiv = resolve_spec(LEROBOT_EQUIVALENT, "lerobot_dp_equivalent")
        log("LeRobot's DiffusionPolicy, from its own environment ...")
        try:
            lerobot = run_lerobot(lerobot_python, lerobot_config(equiv, repeats, equiv.training.batch_size, str(dev)))
            if not quick:
                interleaved = interleaved_chunks(equiv, lerobot_python, rounds, repeats, log, dev)
        except (RuntimeError, OSError, subprocess.TimeoutExpired, json.JSONDecodeError) as exc:
            note = f"the probe did not give a result: {exc}"
    command = "soundact " + " ".join(sys.argv[1:]) if sys.argv and sys.argv[0].endswith("soundact") else "soundact bench"
    md, rows = render(floors, timings, sims, lerobot, note, command, time.time() - t0, interleaved,
                      measured=(at_start, at_end), sim_note=sim_note, heads=heads)
    _write_report(Path(out_md), out_csv, md, rows, {"floors": floors.as_dict(), "lerobot": lerobot})
    return md


def _head_specs(quick: bool) -> list[PolicySpec]:
    specs = [load_spec("ours", "cpu"), resolve_spec(LEROBOT_EQUIVALENT, "lerobot_dp_equivalent"), load_spec("ours")]
    return specs[:1] if quick else specs


def _spec_timings(dev: torch.device, floors: MachineFloors, *, repeats: int, paper_train_batch: int | None,
                  quick: bool, log) -> list[SpecTiming]:
    """Each spec at each precision the device runs; then (not ``quick``) the int8 head and the compiled step."""
    cpu = dev.type == "cpu"
    paper = load_spec("ours")
    specs: list[tuple[PolicySpec, int | None]] = [
        (load_spec("ours", "cpu"), None),
        (resolve_spec(LEROBOT_EQUIVALENT, "lerobot_dp_equivalent"), None),
        (paper, paper_train_batch or (8 if cpu else paper.training.batch_size)),
    ]
    if quick:
        specs = specs[:1]
    timings: list[SpecTiming] = []
    for spec, train_batch in specs:
        batch = spec.training.batch_size if train_batch is None else train_batch
        for precision in precisions_to_run(spec, dev):
            log(f"{spec.name} ({precision}): chunk parts, then training at batch {batch} ...")
            timings.append(bench_spec(spec, floors, precision=precision, train_batch=batch,
                                      repeats=repeats if not quick else 3, train_repeats=5 if not quick else 3,
                                      device=dev))
        if quick:
            continue
        if cpu:  # the opt-in int8 head, the reduced-bytes path of CPUs without native bf16
            log(f"{spec.name} (fp32, int8 head): chunk parts ...")
            timings.append(bench_spec(spec, floors, precision="fp32", train_batch=None, repeats=repeats,
                                      head_weights="int8"))
        # the opt-in compiled step (`--compile`), at the precision `auto` picks; its compilation is not timed
        chosen = precisions_to_run(spec, dev)[0]
        log(f"{spec.name} ({chosen}, compiled head): compiling, then chunk parts ...")
        timings.append(bench_spec(spec, floors, precision=chosen, train_batch=None, repeats=repeats,
                                  compiled=True, device=dev))
        if cpu and native_int8_gemm()[0]:  # int8 copies in the graph: only on CPUs with int8 GEMM instructions
            log(f"{spec.name} ({chosen}, compiled int8 head): compiling, then chunk parts ...")
            timings.append(bench_spec(spec, floors, precision=chosen, train_batch=None, repeats=repeats,
                                      head_weights="int8", compiled=True))
    return timings


def _write_report(out_md: Path, out_csv: str | Path | None, md: str, rows: list[dict], extra: dict) -> None:
    """performance.md, its CSV (beside it unless ``out_csv``) and its JSON (the floors, LeRobot's raw figures)."""
    out_md.parent.mkdir(parents=True, exist_ok=True)
    out_md.write_text(md)
    csv_path = Path(out_csv) if out_csv else out_md.with_suffix(".csv")
    with open(csv_path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["section", "spec", "precision", "part", "value", "unit", "floor"])
        w.writeheader()
        w.writerows(rows)
    (out_md.with_suffix(".json")).write_text(json.dumps(extra, indent=2))
