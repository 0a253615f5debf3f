"""The Diffusion Policy head: params, loss, sampling with each scheduler, precision, state, learning."""

from __future__ import annotations

import copy
import threading

import pytest
import torch
from pydantic import ValidationError

from soundact.heads.diffusion_unet import DiffusionUnetHead, DiffusionUnetParams
from soundact.registry import get_component

# diffusers' DPM-Solver calls np.array on a tensor (its own code, harmless under numpy 2)
pytestmark = pytest.mark.filterwarnings(
    "ignore:__array__ implementation doesn't accept a copy keyword:DeprecationWarning"
)

SMALL = dict(down_dims=[16, 32], kernel_size=3, n_groups=4, step_embed_dim=16)
SCHEDULERS = ["ddim", "ddpm", "dpm_solver"]


def _head(action_dim=2, horizon=8, cond_dim=5, **params) -> DiffusionUnetHead:
    torch.manual_seed(0)
    p = DiffusionUnetParams(**{**SMALL, **params})
    return DiffusionUnetHead(p, action_dim=action_dim, horizon=horizon, cond_dim=cond_dim)


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# -- params ------------------------------------------------------------------------------------------
def test_registered_and_defaults_are_the_papers():
    assert get_component("head", "diffusion_unet") is DiffusionUnetHead
    p = DiffusionUnetParams()
    assert p.down_dims == [256, 512, 1024]
    assert (p.kernel_size, p.n_groups, p.step_embed_dim) == (5, 8, 128)
    assert (p.scheduler, p.num_train_timesteps, p.num_inference_steps) == ("ddim", 50, 16)
    assert (p.beta_schedule, p.clip_sample, p.prediction_type) == ("squaredcos_cap_v2", True, "epsilon")


@pytest.mark.parametrize(
    "params, field, match",
    [
        (dict(down_dims=[]), "down_dims", "at least 1 item"),
        (dict(down_dims=[32, 0]), "down_dims", "entries must be positive channel counts"),
        (dict(kernel_size=4), "kernel_size", "kernel_size must be odd"),
        (dict(down_dims=[32, 60]), None, r"n_groups \(8\) must divide .*\[60\]"),
        (dict(step_embed_dim=127), "step_embed_dim", "must be even"),
        (dict(num_inference_steps=60), None, r"num_inference_steps \(60\) cannot exceed"),
        (dict(scheduler="euler"), "scheduler", "'ddim', 'ddpm' or 'dpm_solver'"),
        (dict(prediction_type="v"), "prediction_type", "'epsilon' or 'sample'"),
        (dict(beta_schedule="linear", beta_start=0.02, beta_end=0.01), None, "beta_end"),
        (dict(down_dim=[32]), "down_dim", "Extra inputs are not permitted"),
    ],
)
def test_invalid_params_are_explained(params, field, match):
    with pytest.raises(ValidationError, match=match) as info:
        DiffusionUnetParams(**params)
    if field is not None:
        assert info.value.errors()[0]["loc"][0] == field


def test_params_round_trip_through_json():
    p = DiffusionUnetParams(**SMALL, scheduler="dpm_solver")
    assert DiffusionUnetParams.model_validate(p.model_dump(mode="json")) == p


def test_bad_dims_are_refused():
    with pytest.raises(ValueError, match="horizon must be an int >= 1"):
        DiffusionUnetHead(DiffusionUnetParams(**SMALL), action_dim=2, horizon=0, cond_dim=3)


# -- training loss -----------------------------------------------------------------------------------
@pytest.mark.parametrize("prediction_type", ["epsilon", "sample"])
@pytest.mark.parametrize("action_dim, horizon", [(1, 1), (3, 16), (2, 10), (7, 5)])
def test_loss_finite_and_grad_on_every_parameter(action_dim, horizon, prediction_type):
    head = _head(action_dim=action_dim, horizon=horizon, prediction_type=prediction_type)
    loss = head.compute_loss(torch.randn(4, 5), torch.rand(4, horizon, action_dim) * 2 - 1)
    assert loss.ndim == 0 and torch.isfinite(loss)
    loss.backward()
    missing = [n for n, p in head.named_parameters() if p.requires_grad and (p.grad is None or p.grad.abs().sum() == 0)]
    assert not missing


def test_loss_is_reproducible_with_a_generator():
    head = _head()
    cond, actions = torch.randn(3, 5), torch.rand(3, 8, 2)
    assert head.compute_loss(cond, actions, _gen(1)) == head.compute_loss(cond, actions, _gen(1))
    assert head.compute_loss(cond, actions, _gen(1)) != head.compute_loss(cond, actions, _gen(2))


def test_wrong_shapes_are_explained():
    head = _head()
    with pytest.raises(ValueError, match=r"actions must have shape \[3, 8, 2\]"):
        head.compute_loss(torch.randn(3, 5), torch.rand(3, 8, 3))
    with pytest.raises(ValueError, match=r"cond must have shape \[B, 5\]"):
        head.sample(torch.randn(3, 4))


# -- sampling ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("prediction_type", ["epsilon", "sample"])
@pytest.mark.parametrize("scheduler", SCHEDULERS)
def test_each_scheduler_samples_deterministically(scheduler, prediction_type):
    head = _head(action_dim=3, horizon=6, scheduler=scheduler, prediction_type=prediction_type)
    cond = torch.randn(4, 5)
    a, b = head.sample(cond, _gen(0)), head.sample(cond, _gen(0))
    assert a.shape == (4, 6, 3) and a.dtype == torch.float32
    assert torch.isfinite(a).all()
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert not torch.allclose(a, head.sample(cond, _gen(1)))


@pytest.mark.parametrize("scheduler", SCHEDULERS)
def test_samplers_use_their_own_scheduler_class_and_step_count(scheduler):
    head = _head(scheduler=scheduler, num_inference_steps=10)
    sched = head.make_sampler()
    assert type(sched).__name__ == {
        "ddim": "DDIMScheduler",
        "ddpm": "DDPMScheduler",
        "dpm_solver": "DPMSolverMultistepScheduler",
    }[scheduler]
    assert len(sched.timesteps) == 10
    assert int(sched.timesteps.max()) < 50


@pytest.mark.parametrize("scheduler", SCHEDULERS)
def test_clip_sample_bounds_the_trajectory(scheduler):
    # inflate the final layer so the untrained net predicts far outside [-1, 1]
    def loud(clip):
        head = _head(scheduler=scheduler, prediction_type="sample", clip_sample=clip)
        with torch.no_grad():
            head.unet.final[-1].bias.fill_(5.0)
        return head.sample(torch.randn(4, 5), _gen(0))

    assert loud(True).abs().max() <= 1.0 + 1e-5
    assert loud(False).abs().max() > 2.0


def test_num_inference_steps_override():
    head = _head()
    cond = torch.randn(2, 5)
    assert not torch.allclose(head.sample(cond, _gen(0), num_inference_steps=4), head.sample(cond, _gen(0)))
    with pytest.raises(ValueError, match=r"num_inference_steps must be in \[1, 50\]"):
        head.sample(cond, num_inference_steps=51)


@pytest.mark.parametrize("scheduler", SCHEDULERS)
def test_sampling_is_stateless(scheduler):
    # a shared, stateful scheduler would make the second call or the loss differ
    head = _head(scheduler=scheduler)
    cond, actions = torch.randn(2, 5), torch.rand(2, 8, 2)
    loss_before = head.compute_loss(cond, actions, _gen(3))
    first = head.sample(cond, _gen(0))
    head.sample(cond, _gen(5), num_inference_steps=3)
    torch.testing.assert_close(head.sample(cond, _gen(0)), first, rtol=0, atol=0)
    assert head.compute_loss(cond, actions, _gen(3)) == loss_before


def test_concurrent_sampling_matches_sequential():
    head = _head(scheduler="dpm_solver")
    conds = [torch.randn(2, 5) for _ in range(4)]
    expected = [head.sample(c, _gen(i)) for i, c in enumerate(conds)]
    got: dict[int, torch.Tensor] = {}

    def run(i):
        got[i] = head.sample(conds[i], _gen(i))

    threads = [threading.Thread(target=run, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i in range(4):
        torch.testing.assert_close(got[i], expected[i], rtol=0, atol=0)


# -- state and precision -----------------------------------------------------------------------------
def test_state_dict_holds_only_the_unet_weights():
    head = _head()
    sd = head.state_dict()
    assert sd and all(k.startswith("unet.") for k in sd)
    assert all(isinstance(v, torch.Tensor) for v in sd.values())
    assert sum(v.numel() for v in sd.values()) == sum(p.numel() for p in head.parameters())


def test_state_dict_and_deepcopy_reproduce_samples():
    head = _head()
    with torch.no_grad():
        for p in head.parameters():
            p.add_(0.01 * torch.randn_like(p))
    other = DiffusionUnetHead(head.params, action_dim=2, horizon=8, cond_dim=5)
    other.load_state_dict(head.state_dict())
    cond = torch.randn(3, 5)
    expected = head.sample(cond, _gen(0))
    torch.testing.assert_close(other.sample(cond, _gen(0)), expected, rtol=0, atol=0)
    torch.testing.assert_close(copy.deepcopy(head).sample(cond, _gen(0)), expected, rtol=0, atol=0)


@pytest.mark.parametrize("scheduler", SCHEDULERS)
def test_bf16_autocast(scheduler):
    head = _head(scheduler=scheduler)
    cond, actions = torch.randn(4, 5), torch.rand(4, 8, 2) * 2 - 1
    ref = head.sample(cond, _gen(0))
    with torch.autocast(device_type="cpu", dtype=torch.bfloat16):
        loss = head.compute_loss(cond, actions)
        out = head.sample(cond, _gen(0))
    assert loss.dtype == torch.float32 and torch.isfinite(loss)
    loss.backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in head.parameters())
    assert out.dtype == torch.float32 and out.shape == ref.shape
    # bf16 changes the numbers a little, not the trajectory
    assert (out - ref).abs().max() < 0.25


def test_default_size_is_the_papers():
    # the paper-size UNet (cond 768 fused + 8 state, 3-d actions, horizon 16): about 74 M parameters
    head = DiffusionUnetHead(DiffusionUnetParams(), action_dim=3, horizon=16, cond_dim=768 + 8)
    n = sum(p.numel() for p in head.parameters())
    assert 73e6 < n < 75e6


# -- learning ----------------------------------------------------------------------------------------
def test_overfits_a_conditional_trajectory():
    """Two conditioning codes, two opposite target trajectories: the trained head must reproduce each one."""
    torch.manual_seed(0)
    head = DiffusionUnetHead(DiffusionUnetParams(down_dims=[32, 64]), action_dim=2, horizon=8, cond_dim=4)
    t = torch.linspace(0, 1, 8)
    one = torch.stack([0.8 * torch.sin(3 * t), 0.5 - t], dim=-1)
    targets = torch.stack([one, -one])
    conds = torch.eye(2, 4)

    def sampled_mse() -> float:
        out = head.sample(conds.repeat(8, 1), _gen(1))
        return float(((out - targets.repeat(8, 1, 1)) ** 2).mean())

    untrained = sampled_mse()
    steps = 300
    opt = torch.optim.AdamW(head.parameters(), lr=2e-3)
    lr = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    for _ in range(steps):
        idx = torch.randint(0, 2, (32,))
        loss = head.compute_loss(conds[idx], targets[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        lr.step()
    trained = sampled_mse()
    # the best cond-blind answer (the mean, zero) scores mean(target^2); the head must beat it by far too
    cond_blind = float((targets**2).mean())
    assert trained < 0.2 * untrained, (untrained, trained)
    assert trained < 0.5 * cond_blind, (cond_blind, trained)


# -- the planned (fast) sampling path ----------------------------------------------------------------
@pytest.mark.parametrize("scheduler", SCHEDULERS)
@pytest.mark.parametrize("batch", [1, 3])
def test_planned_sampling_matches_the_reference_path(scheduler, batch):
    """FiLM projections computed once per chunk give the per-step path's trajectory (float32 tolerance)."""
    head = _head(scheduler=scheduler)
    with torch.no_grad():
        for p in head.parameters():
            p.add_(0.05 * torch.randn_like(p))  # move off the init so the FiLM terms matter
    cond = torch.randn(batch, 5)
    ref = head.sample(cond, _gen(0), reference=True)
    fast = head.sample(cond, _gen(0))
    torch.testing.assert_close(fast, ref, rtol=1e-5, atol=1e-5)


def test_planned_sampling_without_conditioning():
    head = DiffusionUnetHead(DiffusionUnetParams(down_dims=[16, 32], n_groups=4), action_dim=2, horizon=8, cond_dim=0)
    with torch.no_grad():
        for p in head.parameters():
            p.add_(0.05 * torch.randn_like(p))
    cond = torch.zeros(2, 0)
    torch.testing.assert_close(head.sample(cond, _gen(0)), head.sample(cond, _gen(0), reference=True),
                               rtol=1e-5, atol=1e-5)


def test_the_plan_uses_the_film_weights():
    """A plan is not a stale copy: changing a FiLM weight changes the planned sample like the reference one."""
    head = _head()
    cond = torch.randn(1, 5)
    before = head.sample(cond, _gen(0))
    with torch.no_grad():
        head.unet.film_blocks()[0].film[1].weight.add_(1.0)
    after_fast, after_ref = head.sample(cond, _gen(0)), head.sample(cond, _gen(0), reference=True)
    assert (after_fast - before).abs().max() > 1e-3
    torch.testing.assert_close(after_fast, after_ref, rtol=1e-5, atol=1e-5)


def test_on_a_cpu_the_denoising_loop_runs_in_fp32_under_autocast():
    """bf16 is slower than fp32 for batch-1 denoising on a CPU (see _fp32_on_cpu), so under CPU autocast the
    planned loop runs in fp32: exactly the fp32 reference, whatever precision the conditioning came in."""
    head = _head()
    with torch.no_grad():
        for p in head.parameters():
            p.add_(0.05 * torch.randn_like(p))
    cond = torch.randn(2, 5)
    ref = head.sample(cond, _gen(0), reference=True)
    with torch.autocast(device_type="cpu", dtype=torch.bfloat16):
        fast = head.sample(cond.bfloat16(), _gen(0))
        plain_autocast = head.sample(cond, _gen(0), reference=True)
    torch.testing.assert_close(fast, head.sample(cond.bfloat16().float(), _gen(0), reference=True),
                               rtol=1e-5, atol=1e-5)
    assert (plain_autocast - ref).abs().max() > 0  # the reference path does follow autocast: the test can tell
