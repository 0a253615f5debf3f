"""Which floating-point precision a device should run: ``precision: auto`` and its reasons.

bf16 autocast is a large win only where the hardware has bf16 arithmetic: CUDA devices that report bf16 support,
and CPUs with AMX or AVX512-BF16 (oneDNN then runs bf16 GEMMs natively, several times faster than fp32;
measurements: docs/performance.md, "Where the CPU defaults come from"). On any other CPU (AVX2-only x86, most ARM)
torch emulates bf16 through fp32 conversions and the same training step is ~10x *slower* than in fp32. So ``auto``
picks bf16 where it is native and fp32 elsewhere, an explicit ``bf16`` on an emulating CPU is honoured but warned
about once, and every choice comes with a one-line reason that is printed and recorded with the run.

The CPU's flags are not the whole story: ``ONEDNN_MAX_CPU_ISA`` can cap what oneDNN runs below what the CPU has
(and is how this project measures an AVX2-only CPU on an AMX one: docs/performance-lerobot.md), and a kernel or hypervisor
can withhold AMX's tile state. So where the flags say bf16 is native, the cap is read and a 17-MFLOP bf16 GEMM is
timed against the same GEMM in fp32, once per process: emulated bf16 is ~50-100x slower than fp32 there, native
bf16 is faster.
"""

from __future__ import annotations

import functools
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import torch

log = logging.getLogger(__name__)

Precision = Literal["fp32", "bf16"]
REQUESTS = ("auto", "fp32", "bf16")


def cpu_features() -> dict[str, bool]:
    """The CPU flags torch's own dispatcher sees (``torch.cpu.get_capabilities``; older torch: none known)."""
    getter: Callable[[], dict] | None = getattr(torch.cpu, "get_capabilities", None)
    if getter is None:
        return {}
    try:
        return {k: bool(v) for k, v in getter().items() if isinstance(v, (bool, int))}
    except Exception:  # a capability probe must never stop a run; fall back to "unknown" (fp32)
        return {}


# oneDNN's ISA names (its ONEDNN_MAX_CPU_ISA values) by rank; the AVX10 names are aliases of the AVX512 ones
_ONEDNN_ISA_RANK = {
    "SSE41": 0, "AVX": 1, "AVX2": 2, "AVX2_VNNI": 3, "AVX2_VNNI_2": 4, "AVX512_CORE": 5, "AVX512_CORE_VNNI": 6,
    "AVX512_CORE_BF16": 7, "AVX512_CORE_FP16": 8, "AVX10_1_512": 8, "AVX512_CORE_AMX": 9, "AVX10_1_512_AMX": 9,
    "AVX512_CORE_AMX_FP16": 10, "AVX10_1_512_AMX_FP16": 10,
}
_BF16_ISA, _INT8_ISA = "AVX512_CORE_BF16", "AVX512_CORE_VNNI"  # the lowest oneDNN ISA with each instruction set


def onednn_cap_below(isa: str) -> str | None:
    """The ``ONEDNN_MAX_CPU_ISA`` setting if it keeps oneDNN below ``isa`` (so that its instructions go unused
    whatever the CPU has), else None. An unset, ``ALL``/``DEFAULT`` or unknown value caps nothing."""
    cap = os.environ.get("ONEDNN_MAX_CPU_ISA") or os.environ.get("DNNL_MAX_CPU_ISA") or ""
    rank = _ONEDNN_ISA_RANK.get(cap.strip().upper())
    return cap if rank is not None and rank < _ONEDNN_ISA_RANK[isa] else None


def _time_gemms(size: tuple[int, int, int] = (128, 256, 256), repeats: int = 3) -> float:
    """Seconds of a bf16 GEMM over seconds of the same GEMM in fp32 (best of ``repeats`` after a warm-up)."""
    m, k, n = size
    times = {}
    for dtype in (torch.float32, torch.bfloat16):
        a, b = torch.randn(m, k).to(dtype), torch.randn(k, n).to(dtype)
        torch.mm(a, b)  # oneDNN builds its kernel on the first call
        best = float("inf")
        for _ in range(repeats):
            start = time.perf_counter()
            torch.mm(a, b)
            best = min(best, time.perf_counter() - start)
        times[dtype] = max(best, 1e-9)
    return times[torch.bfloat16] / times[torch.float32]


@functools.lru_cache(maxsize=1)
def bf16_gemm_slowdown() -> float:
    """How many times slower a bf16 GEMM ran than fp32 here, measured once per process (~1 ms where bf16 is
    native, ~70 ms where it is emulated). The tests fake it (tests/conftest.py)."""
    return _time_gemms()


SLOWDOWN_LIMIT = 2.0  # native bf16 GEMMs measure 0.2-0.6x fp32's time; emulated ones 50-100x


def native_bf16(device: str | torch.device, features: dict[str, bool] | None = None) -> tuple[bool, str]:
    """(does ``device`` run bf16 natively, why). ``features`` overrides the CPU flags (tests fake them); with the
    real flags, the oneDNN cap and a timed GEMM must agree (module docstring)."""
    device = torch.device(device)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            return False, "no CUDA device is available"
        # bf16 tensor cores came with compute capability 8.0 (Ampere); torch's is_bf16_supported() also says yes
        # where bf16 is only emulated (a V100, a T4), and it asks about the current device, not this one
        index = device.index if device.index is not None else torch.cuda.current_device()
        major, minor = torch.cuda.get_device_capability(index)
        name = torch.cuda.get_device_name(index)
        if major >= 8:
            return True, f"{name} (sm_{major}{minor}) has bf16 tensor cores"
        return False, f"{name} (sm_{major}{minor}) has no bf16 tensor cores (they came with sm_80): emulated"
    if device.type != "cpu":
        return False, f"no bf16 rule for device type {device.type!r}; fp32 is the safe choice"
    feats = cpu_features() if features is None else features
    native = [f for f in ("amx_bf16", "amx_tile", "avx512_bf16", "bf16", "sve_bf16") if feats.get(f)]
    if native:
        flags = ", ".join(native)
        cap = onednn_cap_below(_BF16_ISA)
        if cap is not None:
            return False, f"the CPU has bf16 ({flags}), but ONEDNN_MAX_CPU_ISA={cap} keeps oneDNN from it: emulated"
        if features is None:
            slowdown = bf16_gemm_slowdown()
            if slowdown > SLOWDOWN_LIMIT:
                return False, (f"the CPU reports bf16 ({flags}), but a bf16 GEMM ran {slowdown:.0f}x slower than "
                               "fp32 here (emulated: the OS or hypervisor may withhold AMX)")
        return True, f"the CPU has native bf16 ({flags})"
    capability = torch.backends.cpu.get_cpu_capability()
    return False, f"the CPU ({capability}) has no AMX or AVX512-BF16: bf16 would be emulated, ~10x slower than fp32"


def native_int8_gemm(features: dict[str, bool] | None = None) -> tuple[bool, str]:
    """(does this CPU run oneDNN's int8 GEMM on int8 hardware, why): AMX-INT8 or AVX512-VNNI, and a torch with
    oneDNN's quantized linear. ``features`` overrides the CPU flags (tests fake them). The compiled denoising step
    uses it for int8 weights (:mod:`soundact.accel.packed_conv`); elsewhere int8 goes through fbgemm."""
    feats = cpu_features() if features is None else features
    native = [f for f in ("amx_int8", "avx512_vnni") if feats.get(f)]
    if not native:
        capability = torch.backends.cpu.get_cpu_capability()
        return False, f"the CPU ({capability}) has no AMX-INT8 or AVX512-VNNI"
    cap = onednn_cap_below(_INT8_ISA)
    if cap is not None:
        return False, f"the CPU has {', '.join(native)}, but ONEDNN_MAX_CPU_ISA={cap} keeps oneDNN from it"
    try:
        torch.ops.onednn.qlinear_pointwise.tensor  # noqa: B018 - present in x86 builds of torch >= 2.2
    except (AttributeError, RuntimeError):
        return False, "this torch has no oneDNN quantized linear (onednn::qlinear_pointwise)"
    return True, f"the CPU has int8 GEMM instructions ({', '.join(native)})"


@dataclass(frozen=True)
class PrecisionChoice:
    requested: str
    precision: Precision
    reason: str

    @property
    def bf16(self) -> bool:
        return self.precision == "bf16"

    def describe(self) -> str:
        how = "auto ->" if self.requested == "auto" else "explicit"
        return f"precision {how} {self.precision} on this device: {self.reason}"


_warned: set[tuple[str, str]] = set()


def choose_precision(
    requested: str, device: str | torch.device = "cpu", features: dict[str, bool] | None = None
) -> PrecisionChoice:
    """Resolve ``auto`` | ``fp32`` | ``bf16`` for ``device``; warn once if an explicit bf16 would be emulated."""
    if requested not in REQUESTS:
        raise ValueError(f"precision must be one of {', '.join(REQUESTS)}, got {requested!r}")
    if requested == "fp32":
        return PrecisionChoice("fp32", "fp32", "asked for")
    ok, reason = native_bf16(device, features)
    if requested == "auto":
        return PrecisionChoice("auto", "bf16" if ok else "fp32", reason)
    if not ok:
        key = (str(torch.device(device)), reason)
        if key not in _warned:
            _warned.add(key)
            log.warning("precision bf16 was asked for, but %s; use precision: auto or fp32", reason)
    return PrecisionChoice("bf16", "bf16", reason)


def inference_precision(
    trained_with: str, device: str | torch.device = "cpu", override: str | None = None
) -> PrecisionChoice:
    """The precision evaluation and the runner use for a policy whose spec says ``trained_with``.

    ``override`` (a CLI flag) wins. Otherwise a policy trained in fp32 runs in fp32; one trained in bf16 (or
    ``auto``) runs in whatever this device runs natively: a bf16 checkpoint from an AMX machine evaluated on an
    AVX2 one runs in fp32 rather than ~10x slower in emulated bf16 (bf16 weights were never stored: checkpoints
    hold fp32 weights either way).
    """
    if override is not None:
        return choose_precision(override, device)
    return choose_precision("fp32" if trained_with == "fp32" else "auto", device)
