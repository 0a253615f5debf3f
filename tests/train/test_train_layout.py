"""fp32 training on an x86 CPU lays the ResNet encoders out channels-last; bf16 training and other CPUs do not, and
a training state saved in one layout resumes correctly in the other."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from helpers import synthetic_store, tiny_spec, train_until
from soundact import precision
from soundact.train.step import match_state_layouts
from soundact.train.trainer import Trainer


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "episodes.zarr"
    synthetic_store(path)
    return path


def _capability(monkeypatch, capability: str) -> None:
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: capability)


def _layouts(policy) -> set[bool]:
    return {m.weight.is_contiguous(memory_format=torch.channels_last) and not m.weight.is_contiguous()
            for enc in (policy.vision, policy.audio) for m in enc.modules()
            if isinstance(m, nn.Conv2d) and m.weight.shape[-1] > 1}


@pytest.mark.parametrize("capability, asked, native_bf16, channels_last", [
    ("AVX2", "fp32", False, True),
    ("AVX512", "auto", False, True),   # auto -> fp32 here
    ("AVX512", "auto", True, False),   # auto -> bf16: oneDNN's bf16 NHWC convolutions trained slower
    ("DEFAULT", "fp32", False, False),  # not measured on other CPUs
])
def test_the_layout_follows_the_cpu_and_the_precision(dataset, tmp_path, monkeypatch, capability, asked,
                                                      native_bf16, channels_last):
    _capability(monkeypatch, capability)
    monkeypatch.setattr(precision, "native_bf16", lambda device, features=None: (native_bf16, "faked"))
    trainer = Trainer(tiny_spec("ours", precision=asked), dataset, tmp_path / "run", progress=False)
    trainer.setup()
    assert _layouts(trainer.policy) == {channels_last}
    trainer.finish(completed=False)


def test_a_state_saved_channels_last_resumes_contiguous_with_matching_layouts(dataset, tmp_path, monkeypatch):
    spec = tiny_spec("ours", precision="fp32")
    run = tmp_path / "run"
    _capability(monkeypatch, "AVX2")
    train_until(spec, dataset, run, max_steps=3, stop_after=2, progress=False)
    _capability(monkeypatch, "DEFAULT")
    trainer = Trainer(spec, dataset, run, max_steps=3, progress=False)
    trainer.setup()  # resumes
    assert trainer.steps_done == 2 and _layouts(trainer.policy) == {False}
    for p in trainer.params:
        for value in trainer.optimizer.state[p].values():
            if value.shape == p.shape:
                assert value.stride() == p.stride()
    trainer.finish(completed=False)


def test_matched_layouts_give_fused_adamw_the_reference_update():
    torch.manual_seed(0)
    weight, grads = torch.randn(8, 4, 3, 3), [torch.randn(8, 4, 3, 3) for _ in range(2)]

    def two_steps(layout, state_layout=None):
        p = nn.Parameter(weight.clone().contiguous(memory_format=layout))
        opt = torch.optim.AdamW([p], lr=0.1, fused=True)
        p.grad = grads[0].contiguous(memory_format=layout)
        opt.step()
        if state_layout is not None:  # as a state saved by a run laid out otherwise loads back
            for key in ("exp_avg", "exp_avg_sq"):
                opt.state[p][key] = opt.state[p][key].contiguous(memory_format=state_layout)
            assert match_state_layouts(opt) == 2
        p.grad = grads[1].contiguous(memory_format=layout)
        opt.step()
        return p.detach().contiguous()

    reference = two_steps(torch.contiguous_format)
    resumed = two_steps(torch.channels_last, state_layout=torch.contiguous_format)
    torch.testing.assert_close(resumed, reference, rtol=0, atol=1e-6)
