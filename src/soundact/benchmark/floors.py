"""What this machine can do at best: GEMM rates per precision and memory bandwidth, measured, not looked up.

A figure is only meaningful against its floor: the time the arithmetic would take at the machine's GEMM rate, or
the time its weights take to stream from memory, whichever is larger. At batch 1 a diffusion UNet reads all of its
weights once per denoising step and does little arithmetic with each, so its floor is usually the bandwidth one.
"""

from __future__ import annotations

import os
import platform
import time
from dataclasses import asdict, dataclass, replace

import torch

from ..precision import cpu_features, native_bf16


def median(xs: list[float]) -> float:
    s = sorted(xs)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


def synchronizer(device: str | torch.device = "cpu"):
    """What waits for ``device``'s queued work: nothing on a CPU; a GPU runs kernels asynchronously, so a wall-clock
    time means nothing until the queue has drained."""
    device = torch.device(device)
    if device.type == "cuda":
        return lambda: torch.cuda.synchronize(device)
    return lambda: None


def timed(fn, repeats: int, warmup: int = 1, device: str | torch.device = "cpu") -> list[float]:
    """Seconds per call of ``fn`` (after ``warmup`` untimed calls), each call's queued device work included."""
    sync = synchronizer(device)
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        sync()
        t = time.perf_counter()
        fn()
        sync()
        out.append(time.perf_counter() - t)
    return out


def gemm_gflops(dtype: torch.dtype, repeats: int = 5, budget_s: float = 2.0, device: str | torch.device = "cpu") -> float:
    """Square matmul rate. Starts small so an emulated dtype (bf16 on AVX2: < 1 GFLOP/s) costs seconds, not minutes;
    on a GPU it goes up to 8192, the size at which an H100's bf16 rate is reached."""
    device = torch.device(device)
    n, largest = 256, 8192 if device.type == "cuda" else 2048
    while True:
        a = torch.randn(n, n, dtype=dtype, device=device)
        b = torch.randn(n, n, dtype=dtype, device=device)
        t = median(timed(lambda: a @ b, repeats=3, warmup=1, device=device))  # noqa: B023 (called within this iteration)
        if n >= largest or t * 8 * repeats > budget_s:  # the next size would take too long: measure at this one
            break
        n *= 2
    t = median(timed(lambda: a @ b, repeats=repeats, warmup=1, device=device))
    return 2 * n**3 / t / 1e9


def memory_gbps(mib: int = 512, repeats: int = 5, device: str | torch.device = "cpu") -> tuple[float, float]:
    """(read, copy) bandwidth in GB/s over a buffer far larger than any cache (filled, so pages are real)."""
    x = torch.randn(mib * 2**20 // 4, device=device)
    y = torch.empty_like(x)
    read = median(timed(lambda: x.sum(), repeats, device=device))
    copy = median(timed(lambda: y.copy_(x), repeats, device=device))
    nbytes = x.numel() * 4
    return nbytes / read / 1e9, 2 * nbytes / copy / 1e9


def cpu_model(cpuinfo: str | None = None) -> str:
    """The CPU's model name, with its x86 family and model numbers: virtual machines often report only a product
    line's name, which CPU generations with different instruction sets share."""
    if cpuinfo is None:
        try:
            with open("/proc/cpuinfo") as fh:
                cpuinfo = fh.read(1 << 16)
        except OSError:
            cpuinfo = ""
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        if not line.strip():
            break  # the first processor's block is enough
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    name = fields.get("model name") or platform.processor() or platform.machine()
    if fields.get("cpu family") and fields.get("model"):
        name += f" (family {fields['cpu family']} model {fields['model']})"
    return name


@dataclass
class MachineFloors:
    """The rates of the device the figures run on: the CPU's, or with ``device="cuda"`` the GPU's (``cpu`` then
    names the GPU and ``capability`` its compute capability; the host CPU is in ``host``)."""

    cpu: str
    capability: str
    native_bf16: bool
    bf16_reason: str
    features: str
    threads: int
    torch: str
    fp32_gflops: float
    bf16_gflops: float
    read_gbps: float
    copy_gbps: float
    device: str = "cpu"
    host: str = ""

    def as_dict(self) -> dict:
        return asdict(self)

    def peak_gflops(self, precision: str) -> float:
        return self.bf16_gflops if precision == "bf16" else self.fp32_gflops

    def floor_ms(self, gflop: float, weight_mb: float, precision: str) -> float:
        """The least time ``gflop`` of arithmetic at ``precision`` and reading ``weight_mb`` can take here."""
        return 1e3 * max(gflop / self.peak_gflops(precision), weight_mb / 1e3 / self.read_gbps)

    def best_of(self, other: MachineFloors) -> MachineFloors:
        """The faster of two measurements of each rate: a virtual machine's speed drifts during a long run, and the
        floor must be what the machine can do at its best, so a slow moment never makes a ratio look good."""
        return replace(self, fp32_gflops=max(self.fp32_gflops, other.fp32_gflops),
                       bf16_gflops=max(self.bf16_gflops, other.bf16_gflops),
                       read_gbps=max(self.read_gbps, other.read_gbps), copy_gbps=max(self.copy_gbps, other.copy_gbps))


def measure_floors(device: str | torch.device = "cpu") -> MachineFloors:
    device = torch.device(device)
    if device.type != "cpu":
        return _device_floors(device)
    feats = cpu_features()
    ok, reason = native_bf16("cpu")
    caps = isa_caps()
    read, copy = memory_gbps()
    return MachineFloors(
        cpu=cpu_model(),
        capability=torch.backends.cpu.get_cpu_capability(),
        native_bf16=ok,
        bf16_reason=reason,
        features=" ".join([k for k in ("avx2", "avx512", "avx512_bf16", "amx_tile", "amx_bf16") if feats.get(k)]
                          + ([f"(capped: {caps})"] if caps else [])),
        threads=torch.get_num_threads(),
        torch=torch.__version__,
        fp32_gflops=gemm_gflops(torch.float32),
        bf16_gflops=gemm_gflops(torch.bfloat16),
        read_gbps=read,
        copy_gbps=copy,
        device="cpu",
        host=cpu_model(),
    )


def tf32_note() -> str:
    """What "fp32" means on this GPU: torch lets cuDNN's convolutions use TF32 by default (not its matmuls), so an
    fp32 row's convolutions can run faster than the fp32 GEMM rate its floor assumes."""
    matmul = torch.backends.cuda.matmul.allow_tf32
    conv = torch.backends.cudnn.allow_tf32
    note = f"TF32 in matmuls {'on' if matmul else 'off'}, in cuDNN convolutions {'on' if conv else 'off'}"
    if conv and not matmul:
        note += " (torch's defaults): an fp32 row's convolutions may beat the fp32 GEMM floor"
    return note


def _device_floors(device: torch.device) -> MachineFloors:
    from ..precision import choose_precision

    if device.type != "cuda":
        raise ValueError(f"floors can be measured on a CPU or a CUDA device, not on {device.type!r}")
    choice = choose_precision("auto", device)
    major, minor = torch.cuda.get_device_capability(device)
    read, copy = memory_gbps(mib=2048, device=device)
    return MachineFloors(
        cpu=torch.cuda.get_device_name(device),
        capability=f"CUDA sm_{major}{minor}",
        native_bf16=choice.bf16,
        bf16_reason=choice.reason,
        features=tf32_note(),
        threads=torch.get_num_threads(),
        torch=f"{torch.__version__}, CUDA {torch.version.cuda}",
        fp32_gflops=gemm_gflops(torch.float32, device=device),
        bf16_gflops=gemm_gflops(torch.bfloat16, device=device),
        read_gbps=read,
        copy_gbps=copy,
        device=str(device),
        host=cpu_model(),
    )


def cpu_label() -> str:
    """The CPU model, its dispatch level and whether bf16 is native (AMX / AVX512-BF16) or emulated, for every
    figure a benchmark writes (figures from a CPU with native bf16 and one without must never be confused)."""
    from ..precision import native_bf16

    native, reason = native_bf16("cpu")
    label = f"{cpu_model()} ({torch.backends.cpu.get_cpu_capability()}; bf16 {'native' if native else 'emulated'}: {reason})"
    caps = isa_caps()
    return f"{label}, instruction sets capped by {caps}" if caps else label


ISA_CAP_VARIABLES = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "MKL_ENABLE_INSTRUCTIONS")


def isa_caps() -> str:
    """The environment variables that keep torch, oneDNN or MKL below the CPU's instruction sets (how a CPU with
    AVX-512 stands in for an AVX2-only one: docs/performance-lerobot.md), as ``NAME=value`` pairs; empty if none is
    set."""
    return " ".join(f"{k}={os.environ[k]}" for k in ISA_CAP_VARIABLES if os.environ.get(k))


def thread_note() -> str:
    return os.environ.get("OMP_NUM_THREADS", "unset")
