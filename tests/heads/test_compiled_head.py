"""The opt-in compiled denoising step: same trajectories as the eager path, and a clean fallback when it fails."""

from __future__ import annotations

import logging
import shutil
import threading

import pytest
import torch

from soundact.heads.diffusion_unet import DiffusionUnetHead, DiffusionUnetParams

SMALL = dict(down_dims=[16, 32], n_groups=4, step_embed_dim=16, num_train_timesteps=20, num_inference_steps=4)


def _head(**params) -> DiffusionUnetHead:
    torch.manual_seed(0)
    head = DiffusionUnetHead(DiffusionUnetParams(**{**SMALL, **params}), action_dim=2, horizon=8, cond_dim=5)
    with torch.no_grad():
        for p in head.parameters():
            p.add_(0.05 * torch.randn_like(p))  # off the init, so every FiLM and conv term matters
    return head.eval()


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


HAS_CXX = any(shutil.which(c) for c in ("g++", "c++", "clang++"))


@pytest.mark.slow
@pytest.mark.skipif(not HAS_CXX, reason="inductor needs a C++ compiler (the fallback is tested below)")
def test_the_compiled_step_gives_the_eager_trajectory():
    """Inductor reorders float sums, so equality is to a float32 tolerance, not bitwise (stated: 1e-4)."""
    head = _head()
    cond = torch.randn(1, 5)
    eager = head.sample(cond, _gen(0))
    seconds = head.compile_denoiser()
    assert head.is_compiled, "compilation fell back to eager on a machine that has a C++ compiler"
    assert seconds > 0
    compiled = head.sample(cond, _gen(0))
    torch.testing.assert_close(compiled, eager, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(head.sample(cond, _gen(0), reference=True), eager, rtol=1e-5, atol=1e-5)
    # a changed weight reaches the compiled step (weights are inputs of the graph, not baked-in constants)
    with torch.no_grad():
        head.unet.final[1].bias.add_(0.5)
    moved = head.sample(cond, _gen(0))
    assert (moved - compiled).abs().max() > 1e-3
    torch.testing.assert_close(moved, head.sample(cond, _gen(0), reference=True), rtol=1e-4, atol=1e-4)
    # AsyncPolicyRunner samples in its worker thread, not the thread that compiled (dynamo's config is per thread)
    from_thread: list[torch.Tensor] = []
    worker = threading.Thread(target=lambda: from_thread.append(head.sample(cond, _gen(0))))
    worker.start()
    worker.join()
    assert head.is_compiled
    torch.testing.assert_close(from_thread[0], moved, rtol=1e-5, atol=1e-5)


def test_a_failing_compiler_falls_back_to_eager_with_one_warning(monkeypatch, caplog):
    def broken_compile(fn, **kwargs):
        def compiled(*args):
            raise RuntimeError("inductor: no working C++ compiler\nlong traceback follows")
        return compiled

    monkeypatch.setattr(torch, "compile", broken_compile)
    head = _head()
    cond = torch.randn(1, 5)
    eager = head.sample(cond, _gen(0))
    with caplog.at_level(logging.WARNING, logger="soundact.heads.unet_head"):
        head.compile_denoiser()
        after = head.sample(cond, _gen(0))
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1, [r.getMessage() for r in warnings]
    msg = warnings[0].getMessage()
    assert "RuntimeError: inductor: no working C++ compiler" in msg and "eagerly" in msg
    assert "traceback" not in msg  # the first line of the reason, not the whole dump
    assert not head.is_compiled
    torch.testing.assert_close(after, eager, rtol=0, atol=0)


def test_a_real_error_is_not_blamed_on_the_compiler(monkeypatch, caplog):
    """An error the eager step raises too (a bad trajectory shape) reaches the caller as it is; the compiled step
    stays on and nothing is logged as a compiler failure."""
    monkeypatch.setattr(torch, "compile", lambda fn, **kw: fn)  # the "compiled" step is the eager one
    head = _head()
    head.compile_denoiser(warmup_batch=None)
    plan = head.unet.plan(head.make_sampler().timesteps, torch.randn(1, 5))[0]
    with caplog.at_level(logging.WARNING, logger="soundact.heads.unet_head"), \
            pytest.raises(ValueError, match=r"expected x of shape \[B, T, 2\]"):
        head._denoise(torch.randn(1, 8, 3), plan)
    assert head.is_compiled
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_policy_compile_for_inference_warms_up_under_the_inference_precision(monkeypatch):
    """The warm-up runs under the autocast evaluation will use, so the real calls hit the compiled graph's guards."""
    from soundact.policy import SoundActPolicy
    from soundact.specs import BUILTIN_SPECS, load_spec

    spec = load_spec(BUILTIN_SPECS / "ours.yaml", "cpu", "tiny", "training.precision=bf16")
    policy = SoundActPolicy(spec).eval()
    seen: list[bool] = []

    def fake_compile(self, warmup_batch=1, **kw):
        seen.append(torch.is_autocast_enabled("cpu"))
        return 1.5

    monkeypatch.setattr(DiffusionUnetHead, "compile_denoiser", fake_compile)
    assert policy.compile_for_inference("cpu", "bf16") == 1.5  # explicit, so the same on any CPU kind
    assert policy.compile_for_inference("cpu", "fp32") == 1.5
    assert seen == [True, False]


def test_a_head_without_a_compiled_path_is_left_alone(caplog):
    from soundact.policy import SoundActPolicy
    from soundact.specs import BUILTIN_SPECS, load_spec

    spec = load_spec(BUILTIN_SPECS / "ours.yaml", "cpu", "tiny", {"replace": {"diffusion_unet": "mlp"}})
    policy = SoundActPolicy(spec).eval()
    with caplog.at_level(logging.INFO, logger="soundact.accel"):
        assert policy.compile_for_inference("cpu") == 0.0
    assert any("no compiled path" in r.getMessage() for r in caplog.records)


# -- the compiled step on bf16 weight copies (a native-bf16 CPU under bf16 autocast) ------------------------------


def _packable_layers(head: DiffusionUnetHead) -> list:
    from soundact.accel.packed_conv import PackableConv1d, PackableConvTranspose1d

    return [m for m in head.unet.modules() if isinstance(m, (PackableConv1d, PackableConvTranspose1d))]


def _bf16_sample(head: DiffusionUnetHead, cond: torch.Tensor) -> torch.Tensor:
    with torch.autocast("cpu", dtype=torch.bfloat16):
        return head.sample(cond, _gen(0))


@pytest.mark.slow
@pytest.mark.skipif(not HAS_CXX, reason="inductor needs a C++ compiler (the fallback is tested above)")
def test_the_compiled_step_runs_on_the_bf16_copies_and_sees_weight_changes(monkeypatch):
    """Stated tolerances: compiled against eager on the same bf16 copies 2e-2, against fp32 0.05 (actions in [-1, 1])."""
    from soundact.accel import packed_conv as cpu_weights
    from soundact.heads import unet_head

    monkeypatch.setattr(cpu_weights, "MIN_PACKED_NUMEL", 0)  # every layer of the small UNet takes the bf16 path
    monkeypatch.setattr(unet_head, "_cpu_has_native_bf16", lambda: True)
    head = _head()
    cond = torch.randn(1, 5)
    fp32 = head.sample(cond, _gen(0))
    eager = _bf16_sample(head, cond)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        head.compile_denoiser()
    assert head.is_compiled and head.packed_kind(torch.device("cpu")) is None  # outside autocast: no copies
    compiled = _bf16_sample(head, cond)
    assert head.is_compiled, "compilation fell back to eager on a machine that has a C++ compiler"
    layers = _packable_layers(head)
    assert layers and all(m._packed.graph_kind == "bf16" for m in layers)
    torch.testing.assert_close(compiled, eager, rtol=0, atol=2e-2)
    assert (compiled - fp32).abs().max().item() < 0.05

    # the graph reads the copies: spoiling one (its weight unchanged, so it is not rebuilt) changes the trajectory
    layer = layers[0]
    key, copy = layer._packed.copies["bf16"]
    saved = copy.clone()
    copy.zero_()
    assert (_bf16_sample(head, cond) - compiled).abs().max().item() > 1e-3
    copy.copy_(saved)
    # a changed weight is repacked in place before the next chunk and reaches the graph
    with torch.no_grad():
        layer.weight.mul_(1.5)
    moved = _bf16_sample(head, cond)
    assert layer._packed.copies["bf16"][1] is copy  # the same tensor, refreshed: the graph keeps its input
    assert (moved - compiled).abs().max().item() > 1e-3
    head._compiled_step = None
    torch.testing.assert_close(moved, _bf16_sample(head, cond), rtol=0, atol=2e-2)  # the eager step, new weight


def test_a_compiled_step_takes_int8_copies_only_where_the_cpu_has_int8_gemm(monkeypatch):
    """fbgemm's packed int8 weight cannot be traced; oneDNN's int8 GEMM (AMX-INT8 / AVX512-VNNI) can run in a graph."""
    from soundact.accel import packed_conv as cpu_weights
    from soundact.accel.packed_conv import prepare_for_graph

    head = _head()
    head.cpu_weights = "int8"
    assert head.packed_kind(torch.device("cpu")) == "int8"  # eagerly: fbgemm, on any CPU
    head._compiled_step = object()  # compiled (the step itself is not called here)
    without = (False, "the CPU (AVX2) has no AMX-INT8 or AVX512-VNNI")
    monkeypatch.setattr(cpu_weights, "native_on_cpu", lambda kind: (kind == "bf16", without[1]))
    assert head.packed_kind(torch.device("cpu")) is None
    with pytest.raises(ValueError, match="cannot run inside a compiled graph here: .*AVX2"):
        prepare_for_graph(head.unet, "int8")
    monkeypatch.setattr(cpu_weights, "native_on_cpu", lambda kind: (True, "faked"))
    assert head.packed_kind(torch.device("cpu")) == "int8"
    with pytest.raises(ValueError, match="bf16, int8 or none"):
        prepare_for_graph(head.unet, "fp16")  # type: ignore[arg-type]


def test_in_an_int8_graph_the_large_layers_take_int8_and_the_small_ones_bf16(monkeypatch):
    from soundact.accel import packed_conv as cpu_weights
    from soundact.accel.packed_conv import graph_kind_of, prepare_for_graph, weight_bytes

    head = _head()
    layers = _packable_layers(head)
    line = sorted(m.weight.numel() for m in layers)[len(layers) // 2]
    monkeypatch.setattr(cpu_weights, "MIN_PACKED_NUMEL", line)
    large = [m for m in layers if m.weight.numel() >= line]
    small = [m for m in layers if m.weight.numel() < line]
    assert large and small
    for native_bf16 in (True, False):
        monkeypatch.setattr(cpu_weights, "native_on_cpu", lambda kind, b=native_bf16: (kind == "int8" or b, "faked"))
        prepare_for_graph(head.unet, "int8")
        assert all(m._packed.graph_kind == "int8" for m in large)
        assert all(m._packed.graph_kind == ("bf16" if native_bf16 else None) for m in small)
        assert [graph_kind_of(m, "int8") for m in layers] == [m._packed.graph_kind for m in layers]
        rows, scale = large[0]._packed.copies["int8_graph"][1]
        assert rows.dtype == torch.int8 and rows.shape == (large[0].weight.shape[0], large[0].weight[0].numel())
        assert scale.shape == (rows.shape[0],)
        fp32 = sum(p.numel() * 4 for p in head.parameters())
        saved = sum(m.weight.numel() * 3 for m in large) + sum(m.weight.numel() * 2 for m in small if native_bf16)
        assert weight_bytes(head, "int8", in_graph=True) == fp32 - saved


def _native_int8() -> bool:
    from soundact.precision import native_int8_gemm

    return native_int8_gemm()[0]


@pytest.mark.slow
@pytest.mark.skipif(not HAS_CXX, reason="inductor needs a C++ compiler (the fallback is tested above)")
@pytest.mark.skipif(not _native_int8(), reason="oneDNN's int8 GEMM needs AMX-INT8 or AVX512-VNNI (faked above)")
def test_the_compiled_step_runs_on_the_int8_copies_and_sees_weight_changes(monkeypatch):
    """Stated tolerances (actions in [-1, 1]): compiled int8 against the fp32 loop 0.05, against eager int8 (fbgemm,
    other activation rounding) 0.05."""
    from soundact.accel import packed_conv as cpu_weights

    head = _head()
    layers = _packable_layers(head)
    line = sorted(m.weight.numel() for m in layers)[len(layers) // 2]
    monkeypatch.setattr(cpu_weights, "MIN_PACKED_NUMEL", line)  # half the layers int8, the rest bf16 in the graph
    cond = torch.randn(1, 5)
    fp32 = head.sample(cond, _gen(0))
    head.cpu_weights = "int8"
    eager = head.sample(cond, _gen(0))
    head.compile_denoiser()
    compiled = head.sample(cond, _gen(0))
    assert head.is_compiled, "compilation fell back to eager on a machine that has a C++ compiler"
    large = [m for m in layers if m._packed.graph_kind == "int8"]
    assert large and len(large) < len(layers)
    assert (compiled - fp32).abs().max().item() < 0.05
    assert (compiled - eager).abs().max().item() < 0.05
    assert (compiled - fp32).abs().max().item() > 0  # it did run on the rounded weights

    # the graph reads the int8 copies (and oneDNN repacks a copy that changed in place)
    rows, _ = large[0]._packed.copies["int8_graph"][1]
    saved = rows.clone()
    rows.zero_()
    assert (head.sample(cond, _gen(0)) - compiled).abs().max().item() > 1e-3
    rows.copy_(saved)
    torch.testing.assert_close(head.sample(cond, _gen(0)), compiled)
    # a changed weight is requantised in place before the next chunk and reaches the graph
    with torch.no_grad():
        large[0].weight.mul_(1.5)
    moved = head.sample(cond, _gen(0))
    assert large[0]._packed.copies["int8_graph"][1][0] is rows
    assert (moved - compiled).abs().max().item() > 1e-3
    head._compiled_step = None
    assert (moved - head.sample(cond, _gen(0))).abs().max().item() < 0.05  # eager int8 with the new weight


def test_inside_a_graph_every_layer_takes_its_bf16_copy():
    """Eagerly only layers of MIN_PACKED_NUMEL weights pack (the small head here has none); in a compiled graph the
    casts are fused, so every layer does (MIN_GRAPH_PACKED_NUMEL)."""
    import pickle

    from soundact.accel.packed_conv import MIN_PACKED_NUMEL, _packable, prepare_for_graph

    head = _head()
    layers = _packable_layers(head)
    assert layers and all(m.weight.numel() < MIN_PACKED_NUMEL and not _packable(m) for m in layers)
    prepare_for_graph(head.unet, "bf16")
    assert all(m._packed.graph_kind == "bf16" and m._packed.copies["bf16"][1].dtype == torch.bfloat16 for m in layers)
    restored = pickle.loads(pickle.dumps(layers[0]))  # copies and kind are not pickled: rebuilt where used
    assert restored._packed.graph_kind is None and not restored._packed
    prepare_for_graph(head.unet, None)
    assert all(m._packed.graph_kind is None for m in layers)
