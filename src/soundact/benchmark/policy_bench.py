"""Chunk latency per part at batch 1 and training throughput of a spec, each beside its floor.

Random weights and random inputs of the spec's shapes: speed does not depend on what the weights are. Every
figure is a median over repeats after a warm-up, measured in this process one after the other (never beside
another torch job: two on two cores slow each other ~20x).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

import torch
from torch.utils.flop_counter import FlopCounterMode

from ..accel import prepare_for_cpu_training, prepare_for_inference
from ..accel.packed_conv import weight_bytes
from ..heads.diffusion_unet import DiffusionUnetHead
from ..policy import SoundActPolicy
from ..precision import choose_precision
from ..specs import PolicySpec
from .floors import MachineFloors, median, timed


@dataclass
class PartTiming:
    part: str
    ms: float
    gflop: float
    weight_mb: float  # bytes the part must read from memory (weights at the size the part reads them, once per use)
    floor_ms: float

    @property
    def ratio(self) -> float:
        return self.ms / self.floor_ms if self.floor_ms > 0 else float("nan")


@dataclass
class SpecTiming:
    spec: str
    precision: str
    parts: list[PartTiming] = field(default_factory=list)
    train_batch: int = 0
    train_step_s: float = float("nan")
    train_samples_per_s: float = float("nan")
    train_floor_s: float = float("nan")
    compute_precision: str = "fp32"  # the arithmetic's precision, whose GEMM rate the floors use
    train_gflop: float = float("nan")  # one step's arithmetic: 3 x the forward's

    def refloor(self, floors: MachineFloors) -> None:
        """Recompute every floor from the parts' work with ``floors`` (the best rates seen in the run)."""
        for p in self.parts:
            if p.part != "chunk":
                p.floor_ms = floors.floor_ms(p.gflop, p.weight_mb, self.compute_precision)
        for p in self.parts:
            if p.part == "chunk":
                p.floor_ms = sum(q.floor_ms for q in self.parts if q.part not in ("chunk", "head, one step"))
        if self.train_batch:
            self.train_floor_s = self.train_gflop / floors.peak_gflops(self.compute_precision)


def autocast_for(precision: str, device: str | torch.device = "cpu"):
    if precision != "bf16":
        return contextlib.nullcontext()
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)


def random_batch(spec: PolicySpec, batch: int, with_action: bool = False, seed: int = 0,
                 device: str | torch.device = "cpu", history_steps: int | None = None) -> dict[str, torch.Tensor]:
    """A batch of random observations (and actions) of the spec's shapes; ``history_steps``: with the history an
    audio memory is unrolled over in training (its per-step features, states and a full mask)."""
    g = torch.Generator().manual_seed(seed)
    o, a = spec.observation, spec.action
    out = {"state": torch.randn(batch, o.n_obs_steps, o.state_dim, generator=g)}
    if spec.vision_encoder is not None:
        out["image"] = torch.randint(0, 256, (batch, o.n_obs_steps, 3, o.image_size, o.image_size),
                                     generator=g, dtype=torch.uint8)
    if spec.audio_encoder is not None:
        out["audio"] = 0.1 * torch.randn(batch, o.audio_channels, o.audio_samples, generator=g)
    if with_action:
        out["action"] = torch.randn(batch, a.horizon, a.dim, generator=g)
    if history_steps:
        from ..memory.features import N_FEATURES
        from ..registry import get_component

        assert spec.memory is not None  # (history_steps is asked for only with a memory)
        n_features = getattr(get_component("memory", spec.memory.name), "n_features", N_FEATURES)
        out["history"] = 0.3 * torch.randn(batch, history_steps, n_features, generator=g)
        out["history_state"] = torch.randn(batch, history_steps, o.state_dim, generator=g)
        out["history_mask"] = torch.ones(batch, history_steps, dtype=torch.bool)
    return {k: v.to(device) for k, v in out.items()}  # drawn on the CPU, so every device sees the same numbers


def fitted_policy(spec: PolicySpec, device: str | torch.device = "cpu") -> SoundActPolicy:
    torch.manual_seed(0)
    policy = SoundActPolicy(spec)
    o, a = spec.observation, spec.action
    policy.normalizer.fit({"state": torch.randn(64, o.state_dim), "action": torch.randn(64, a.dim)})
    return policy.to(device)


def _flops(fn) -> float:
    # the fused transformer fast path does not run under the counter's dispatch mode with autocast; its
    # arithmetic is the same as the plain path's, so count that one
    fast = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        with FlopCounterMode(display=False) as counter:
            fn()
    finally:
        torch.backends.mha.set_fastpath_enabled(fast)
    return counter.get_total_flops() / 1e9


def _param_mb(module: torch.nn.Module | None, exclude: str | None = None) -> float:
    if module is None:
        return 0.0
    return sum(p.numel() * p.element_size() for n, p in module.named_parameters()
               if exclude is None or exclude not in n) / 1e6


def chunk_parts(spec: PolicySpec, floors: MachineFloors, precision: str, repeats: int = 5,
                head_weights: str = "auto", compiled: bool = False,
                device: str | torch.device = "cpu") -> tuple[list[PartTiming], bool]:
    """The parts' timings, and whether the head ran compiled (False also where compiling failed and the head fell
    back to its eager step, so that a row is never labelled compiled when it was not)."""
    device = torch.device(device)
    policy = fitted_policy(spec, device).eval()
    prepare_for_inference(policy, device)  # as load_policy does
    policy.set_head_weights(head_weights)
    if compiled:  # the opt-in of `soundact eval/run --compile`, warmed up (compiled) before anything is timed
        policy.compile_for_inference(device, precision)
    obs = random_batch(spec, 1, device=device)
    steps = getattr(policy.head.params, "num_inference_steps", 1)

    def floor_ms(gflop: float, mb: float) -> float:
        return floors.floor_ms(gflop, mb, precision)

    def ms(run) -> float:
        return 1e3 * median(timed(run, repeats, device=device))

    parts: list[PartTiming] = []
    with torch.no_grad(), autocast_for(precision, device):
        tokens = []
        vision, audio = policy.vision, policy.audio  # bound here, so the lambdas see them checked
        if vision is not None:
            images = obs["image"].float() / 255.0
            run = lambda: vision(images)  # noqa: E731
            gf, mb = _flops(run), _param_mb(vision)
            parts.append(PartTiming("vision", ms(run), gf, mb, floor_ms(gf, mb)))
            tokens.append(run())
        if audio is not None:
            run = lambda: audio(obs["audio"])  # noqa: E731
            gf, mb = _flops(run), _param_mb(audio)
            parts.append(PartTiming("audio", ms(run), gf, mb, floor_ms(gf, mb)))
            tokens.append(run())
        joined = torch.cat(tokens, dim=1)
        run = lambda: policy.fusion(joined, policy.modality_ids)  # noqa: E731
        gf, mb = _flops(run), _param_mb(policy.fusion)
        parts.append(PartTiming("fusion", ms(run), gf, mb, floor_ms(gf, mb)))
        cond = policy.encode(obs)
        run = lambda: policy.head.sample(cond)  # noqa: E731
        gf = _flops(run)
        # every denoising step reads the UNet's weights once (its large convolutions' bf16 copies, where the loop
        # uses them); the FiLM projections are read once per chunk
        packed = policy.head.packed_kind(device) if isinstance(policy.head, DiffusionUnetHead) else None
        in_graph = bool(getattr(policy.head, "is_compiled", False))
        per_step = weight_bytes(policy.head, packed, exclude=".film.", in_graph=in_graph) / 1e6
        mb = steps * per_step + (_param_mb(policy.head) - _param_mb(policy.head, ".film."))
        head_ms = ms(run)
        parts.append(PartTiming(f"head ({steps} steps)", head_ms, gf, mb, floor_ms(gf, mb)))
        parts.append(PartTiming("head, one step", head_ms / steps, gf / steps, mb / steps, floor_ms(gf, mb) / steps))
        run = lambda: policy.predict_action_chunk(obs)  # noqa: E731
        total = ms(run)
        gf_all = sum(p.gflop for p in parts if p.part != "head, one step")
        mb_all = sum(p.weight_mb for p in parts if p.part != "head, one step")
        parts.append(PartTiming("chunk", total, gf_all, mb_all, sum(p.floor_ms for p in parts
                                                                    if p.part != "head, one step")))
    return parts, bool(getattr(policy.head, "is_compiled", False))


def train_throughput(spec: PolicySpec, floors: MachineFloors, precision: str, batch: int,
                     repeats: int = 3, device: str | torch.device = "cpu") -> tuple[float, float, float]:
    """(seconds per optimizer step, floor seconds, GFLOP of one step) at ``batch``: forward loss, backward, clip, AdamW, EMA, built
    as the trainer builds them."""
    device = torch.device(device)
    policy = fitted_policy(spec, device).train()
    if device.type == "cpu":
        prepare_for_cpu_training(policy, precision == "bf16")  # as the trainer lays it out
    policy.warm_up_augmentations()  # the timed steps measure the steady state, not the noise bank's filling
    step = training_step(policy, spec, precision, device)
    data = random_batch(spec, batch, with_action=True, device=device)
    with autocast_for(precision, device):
        fwd_gflop = _flops(lambda: policy.compute_loss(data))
    floor = 3 * fwd_gflop / floors.peak_gflops(precision)  # backward ~ twice the forward's arithmetic
    # five untimed steps: the first few of a process are slower (the optimizer's state, the allocator, oneDNN's
    # kernels for each shape and precision), and the trainer's own figure is its steady state
    return median(timed(lambda: step(data), repeats, warmup=5, device=device)), floor, 3 * fwd_gflop


def training_step(policy: SoundActPolicy, spec: PolicySpec, precision: str, device: str | torch.device = "cpu"):
    """``step(batch)``: one optimizer step, the trainer's own (:func:`soundact.train.step.optimizer_step`: forward
    loss under ``precision``, backward, gradient clipping, AdamW, the EMA), with its optimizer and EMA built as the
    trainer builds them. The trainer's learning-rate schedule is a scalar update, left out."""
    from ..train.step import make_ema, make_optimizer, optimizer_step

    params = [p for p in policy.parameters() if p.requires_grad]
    opt, ema = make_optimizer(params, spec.training), make_ema(params, spec.training)

    def step(data: dict[str, torch.Tensor]) -> None:
        optimizer_step(policy, data, optimizer=opt, params=params, ema=ema, grad_clip=spec.training.grad_clip,
                       bf16=precision == "bf16")

    return step


def bench_spec(spec: PolicySpec, floors: MachineFloors, *, precision: str, train_batch: int | None,
               repeats: int = 5, train_repeats: int = 5, head_weights: str = "auto",
               compiled: bool = False, device: str | torch.device = "cpu") -> SpecTiming:
    """``head_weights="int8"`` labels its rows ``<precision>, int8 head``, ``compiled`` ``<precision>, compiled head``,
    the two together ``<precision>, compiled int8 head``. Both are about the chunk: ask for no training with them,
    it would be the same."""
    weights = "" if head_weights == "auto" else f"{head_weights} "
    label = f"{precision}, compiled {weights}head" if compiled else f"{precision}, {weights}head" if weights else precision
    parts, ran_compiled = chunk_parts(spec, floors, precision, repeats, head_weights, compiled, device)
    if compiled and not ran_compiled:
        label += " (compiling failed: ran eagerly)"
    out = SpecTiming(spec.name, label, parts, compute_precision=precision)
    if train_batch:
        out.train_batch = train_batch
        out.train_step_s, out.train_floor_s, out.train_gflop = train_throughput(spec, floors, precision, train_batch,
                                                                                train_repeats, device)
        out.train_samples_per_s = train_batch / out.train_step_s
    return out


def precisions_to_run(spec: PolicySpec, device: str | torch.device = "cpu") -> list[str]:
    """The precision ``auto`` picks here, and fp32 beside it when that differs (to show what the choice buys)."""
    chosen = choose_precision(spec.training.precision, device).precision
    return [chosen] if chosen == "fp32" else [chosen, "fp32"]
