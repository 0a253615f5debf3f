"""``precision: auto`` for training on a CPU: decided by timing the spec's own training step here, not by a flag.

A CPU with native bf16 (AMX, AVX512-BF16) does not always train faster in bf16: a small spec's convolutions,
normalisations and elementwise work gain nothing from bf16 and pay for the casts, so a whole step can be slower
even where bf16 GEMMs alone are several times faster (docs/training.md has the measurements). So where the flags say
bf16 is native, ``auto`` times the spec's own optimizer step (:func:`soundact.train.step.optimizer_step`, random
weights and a random batch of the spec's size) in both precisions, in turn, and takes bf16 only where it is faster
by more than :data:`NOISE`; fp32 otherwise, since it gives the same numbers on every machine. On a GPU, and where bf16
is not native, the flag rule stands.

A decision costs a few steps of each (seconds for the CPU profile) and is cached per CPU model, torch version and
the spec's shapes (everything but its name and training schedule) in ``$SOUNDACT_CACHE_DIR`` (default
``~/.cache/soundact``)/``precision.json``; the run records the timings in its log and the choice in its spec.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch

from ..precision import Precision, PrecisionChoice
from ..specs import PolicySpec

log = logging.getLogger(__name__)

NOISE = 0.05  # bf16 must be this much faster: above the spread of a few interleaved step timings
ROUNDS = 3
CACHE_FILE = "precision.json"

Timer = Callable[[PolicySpec, torch.device], tuple[float, float]]


def cache_dir() -> Path:
    return Path(os.environ.get("SOUNDACT_CACHE_DIR") or Path.home() / ".cache" / "soundact")


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def shape_key(spec: PolicySpec) -> str:
    """What the step's cost depends on: the spec without its name, description and training schedule (the batch
    size and the precision's own field excepted), the CPU model and the torch version."""
    data = spec.model_dump(mode="json", exclude={"name", "description", "composed_from"})
    training = data.pop("training", {}) or {}
    data["batch_size"] = training.get("batch_size")
    text = json.dumps({"spec": data, "cpu": cpu_model(), "torch": torch.__version__, "threads": torch.get_num_threads()},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def time_training_step(spec: PolicySpec, device: torch.device, rounds: int = ROUNDS) -> tuple[float, float]:
    """(fp32 seconds, bf16 seconds) per optimizer step of ``spec`` here: medians of ``rounds`` interleaved steps
    after one untimed step each."""
    from ..accel import prepare_for_cpu_training
    from ..benchmark.policy_bench import fitted_policy, random_batch
    from .step import make_ema, make_optimizer, optimizer_step

    steps = {}
    for precision in ("fp32", "bf16"):
        policy = fitted_policy(spec, device).train()
        prepare_for_cpu_training(policy, precision == "bf16")
        params = [p for p in policy.parameters() if p.requires_grad]
        opt, ema = make_optimizer(params, spec.training), make_ema(params, spec.training)
        history = policy.memory.history_steps if policy.memory is not None else None
        batch = random_batch(spec, spec.training.batch_size, with_action=True, device=device, history_steps=history)

        def step(policy=policy, params=params, opt=opt, ema=ema, batch=batch, bf16=precision == "bf16") -> None:
            optimizer_step(policy, batch, optimizer=opt, params=params, ema=ema,
                           grad_clip=spec.training.grad_clip, bf16=bf16)

        step()
        steps[precision] = step
    times: dict[str, list[float]] = {"fp32": [], "bf16": []}
    for _ in range(rounds):
        for precision, step in steps.items():
            t = time.perf_counter()
            step()
            times[precision].append(time.perf_counter() - t)
    return statistics.median(times["fp32"]), statistics.median(times["bf16"])


def timed_choice(spec: PolicySpec, device: str | torch.device, flag_choice: PrecisionChoice, *,
                 timer: Timer | None = None, use_cache: bool = True) -> PrecisionChoice:
    """The training precision for ``spec`` on ``device``: ``flag_choice`` (from :func:`choose_precision`) unless
    it is an ``auto`` that chose bf16 on a CPU, which is then checked by timing (module docstring). A timing that
    fails (a spec the random batch cannot feed) keeps the flag's choice, with a warning."""
    device = torch.device(device)
    if flag_choice.requested != "auto" or not flag_choice.bf16 or device.type != "cpu":
        return flag_choice
    key = shape_key(spec)
    path = cache_dir() / CACHE_FILE
    cache = _read(path) if use_cache else {}
    how = "cached"
    if key in cache:
        fp32_s, bf16_s = cache[key]["fp32_s"], cache[key]["bf16_s"]
    else:
        try:
            fp32_s, bf16_s = (timer or time_training_step)(spec, device)
        except Exception as exc:  # noqa: BLE001 - the flag's choice is a safe fallback; the reason is logged
            log.warning("precision auto: timing the training step failed (%s: %s); keeping %s",
                        type(exc).__name__, str(exc).splitlines()[0][:200] if str(exc) else "", flag_choice.precision)
            return flag_choice
        how = "timed now"
        if use_cache:
            cache[key] = {"fp32_s": fp32_s, "bf16_s": bf16_s, "cpu": cpu_model(), "spec": spec.name}
            _write(path, cache)
    faster: Precision = "bf16" if bf16_s < fp32_s * (1 - NOISE) else "fp32"
    reason = (f"{flag_choice.reason}; this spec's training step here ({how}): fp32 {1e3 * fp32_s:.0f} ms, bf16 "
              f"{1e3 * bf16_s:.0f} ms, so {faster}" + ("" if faster == "bf16" else
                                                        f" (bf16 is not {NOISE:.0%} faster)"))
    return PrecisionChoice("auto", faster, reason)


def saved_precision(spec_file: Path) -> Precision | None:
    """The precision a run folder's saved spec was resolved to (``fp32`` / ``bf16``), if it has one."""
    import yaml

    try:
        data = yaml.safe_load(spec_file.read_text())
    except (OSError, yaml.YAMLError):
        return None
    training = data.get("training") if isinstance(data, dict) else None
    precision = training.get("precision") if isinstance(training, dict) else None
    if precision == "fp32" or precision == "bf16":
        return precision
    return None


def _read(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}  # no cache yet, or one this version cannot read: time again


def _write(path: Path, data: dict) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}")
        tmp.write_text(json.dumps(data, indent=1, sort_keys=True))
        os.replace(tmp, path)  # whole or not at all: two runs starting at once each write a complete file
    except OSError as exc:
        log.info("precision auto: could not cache the timing in %s (%s)", path, exc)
