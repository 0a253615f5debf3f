"""Which floating-point precision a device should run: ``precision: auto`` and its reasons.

bf16 autocast is a large win only where the hardware has bf16 arithmetic: CUDA devices that report bf16 support,
and CPUs with AMX or AVX512-BF16 (oneDNN then runs bf16 GEMMs natively; an AMX Xeon does ~5x its fp32 rate). On
any other CPU (AVX2-only x86, most ARM) torch emulates bf16 through fp32 conversions and the same training step is
~10x *slower* than in fp32. So ``auto`` picks bf16 where it is native and fp32 elsewhere, an explicit ``bf16`` on an
emulating CPU is honoured but warned about once, and every choice comes with a one-line reason that is printed and
recorded with the run.
"""

from __future__ import annotations

import logging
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


def native_bf16(device: str | torch.device, features: dict[str, bool] | None = None) -> tuple[bool, str]:
    """(does ``device`` run bf16 natively, why). ``features`` overrides the CPU flags (tests fake them)."""
    device = torch.device(device)
    if device.type == "cuda":
        ok = torch.cuda.is_available() and torch.cuda.is_bf16_supported()
        name = torch.cuda.get_device_name(device) if torch.cuda.is_available() else "CUDA"
        return ok, f"{name} {'supports' if ok else 'does not support'} bf16"
    if device.type != "cpu":
        return False, f"no bf16 rule for device type {device.type!r}; fp32 is the safe choice"
    feats = cpu_features() if features is None else features
    native = [f for f in ("amx_bf16", "amx_tile", "avx512_bf16", "bf16", "sve_bf16") if feats.get(f)]
    if native:
        return True, f"the CPU has native bf16 ({', '.join(native)})"
    capability = torch.backends.cpu.get_cpu_capability()
    return False, f"the CPU ({capability}) has no AMX or AVX512-BF16: bf16 would be emulated, ~10x slower than fp32"


def native_int8_gemm(features: dict[str, bool] | None = None) -> tuple[bool, str]:
    """(does this CPU run oneDNN's int8 GEMM on int8 hardware, why): AMX-INT8 or AVX512-VNNI, and a torch with
    oneDNN's quantized linear. ``features`` overrides the CPU flags (tests fake them). The compiled denoising step
    uses it for int8 weights (:mod:`soundact.heads.cpu_weights`); elsewhere int8 goes through fbgemm."""
    feats = cpu_features() if features is None else features
    native = [f for f in ("amx_int8", "avx512_vnni") if feats.get(f)]
    if not native:
        capability = torch.backends.cpu.get_cpu_capability()
        return False, f"the CPU ({capability}) has no AMX-INT8 or AVX512-VNNI"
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
