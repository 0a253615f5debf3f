"""The flow-matching head: params, loss, the time-sampling rules, the solvers, the planned path against the
reference, the committed prefix (real-time chunking), learning in one and two steps, and bad input."""

from __future__ import annotations

import math

import pytest
import torch
from pydantic import ValidationError

from soundact.heads.flow_unet import FlowUnetHead, sample_times
from soundact.heads.params import FlowUnetParams
from soundact.registry import get_component

SMALL = dict(down_dims=[16, 32], kernel_size=3, n_groups=4, step_embed_dim=16)


def _head(action_dim=2, horizon=8, cond_dim=5, **params) -> FlowUnetHead:
    torch.manual_seed(0)
    return FlowUnetHead(FlowUnetParams(**{**SMALL, **params}), action_dim=action_dim, horizon=horizon,
                        cond_dim=cond_dim)


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_registered_with_few_step_defaults():
    assert get_component("head", "flow_unet") is FlowUnetHead
    p = FlowUnetParams()
    assert (p.num_inference_steps, p.solver, p.time_sampling) == (2, "euler", "u_shaped")
    assert p.down_dims == [256, 512, 1024]  # the same UNet as the diffusion head


@pytest.mark.parametrize("params, match", [
    (dict(num_inference_steps=0), "greater than 0"),
    (dict(num_inference_steps=101), "less than or equal to 100"),
    (dict(solver="rk4"), "'euler' or 'midpoint'"),
    (dict(time_sampling="logit"), "'u_shaped', 'uniform' or 'beta'"),
    (dict(down_dims=[32, 60]), r"n_groups \(8\) must divide"),
    (dict(scheduler="ddim"), "Extra inputs are not permitted"),  # a DDIM option given to a flow head
])
def test_invalid_params_are_explained(params, match):
    with pytest.raises(ValidationError, match=match):
        FlowUnetParams(**params)


def test_time_sampling_rules_have_their_shapes():
    n = 200_000
    u = sample_times(n, "uniform", 4.0, _gen(), torch.device("cpu"))
    ushape = sample_times(n, "u_shaped", 4.0, _gen(), torch.device("cpu"))
    beta = sample_times(n, "beta", 4.0, _gen(), torch.device("cpu"))
    for t in (u, ushape, beta):
        assert float(t.min()) >= 0.0 and float(t.max()) <= 1.0
    ends = lambda t: float(((t < 0.1) | (t > 0.9)).float().mean())  # noqa: E731
    # cosh(a (t - 1/2)) with a = 4: the mass within 0.1 of either end, by its CDF
    expected = 1 - math.sinh(4 * 0.4) / math.sinh(2.0)
    assert ends(ushape) == pytest.approx(expected, abs=0.01) and ends(ushape) > ends(u) + 0.1
    assert float(u.mean()) == pytest.approx(0.5, abs=0.01)
    assert float(beta.mean()) == pytest.approx(1 - 0.999 * 0.6, abs=0.01)  # E[u] of Beta(1.5, 1) is 0.6


def test_loss_is_the_velocity_regression_and_reproducible():
    head = _head()
    cond, actions = torch.randn(4, 5), torch.rand(4, 8, 2) * 2 - 1
    a, b = head.compute_loss(cond, actions, _gen(3)), head.compute_loss(cond, actions, _gen(3))
    assert torch.isfinite(a) and a.item() == b.item()
    a.backward()
    assert all(p.grad is not None for p in head.parameters())
    # against the definition: draw the same noise and times, regress actions - noise
    g = _gen(3)
    noise = torch.randn(4, 8, 2, generator=g)
    t = sample_times(4, "u_shaped", 4.0, g, torch.device("cpu"))
    x_t = (1 - t[:, None, None]) * noise + t[:, None, None] * actions
    want = torch.nn.functional.mse_loss(head.unet(x_t, t * 1000.0, cond), actions - noise)
    torch.testing.assert_close(a.detach(), want.detach())


@pytest.mark.parametrize("solver", ["euler", "midpoint"])
@pytest.mark.parametrize("steps", [1, 2, 5])
def test_planned_sampling_matches_the_reference_path(solver, steps):
    head = _head(solver=solver).eval()
    cond = torch.randn(3, 5)
    fast = head.sample(cond, _gen(1), num_inference_steps=steps)
    ref = head.sample(cond, _gen(1), num_inference_steps=steps, reference=True)
    torch.testing.assert_close(fast, ref, atol=1e-5, rtol=1e-5)


def _evaluations(head, steps) -> int:
    calls = []
    handle = head.unet.final.register_forward_hook(lambda *_: calls.append(1))
    head.sample(torch.randn(1, 5), _gen(), num_inference_steps=steps)
    handle.remove()
    return len(calls)


def test_the_solvers_evaluate_the_network_as_often_as_they_say():
    assert _evaluations(_head(solver="euler").eval(), 3) == 3
    assert _evaluations(_head(solver="midpoint").eval(), 3) == 6


def test_one_euler_step_is_noise_plus_the_velocity_at_zero():
    head = _head(clip_sample=False).eval()
    cond = torch.randn(2, 5)
    out = head.sample(cond, _gen(4), num_inference_steps=1, reference=True)
    noise = torch.randn(2, 8, 2, generator=_gen(4))
    torch.testing.assert_close(out, noise + head.unet(noise, torch.zeros(2), cond))


def test_bad_step_counts_and_prefixes_are_refused():
    head = _head().eval()
    cond = torch.randn(2, 5)
    for bad in (0, -1, 101, 2.0):
        with pytest.raises(ValueError, match="num_inference_steps must be an int in"):
            head.sample(cond, num_inference_steps=bad)
    for shape in ((2, 8, 2), (2, 3, 1), (1, 3, 2)):
        with pytest.raises(ValueError, match="prefix must have shape"):
            head.sample(cond, prefix=torch.zeros(shape))
    with pytest.raises(ValueError, match=r"cond must have shape \[B, 5\]"):
        head.sample(torch.randn(2, 4))
    with pytest.raises(ValueError, match=r"actions must have shape \[2, 8, 2\]"):
        head.compute_loss(cond, torch.zeros(2, 7, 2))


@pytest.mark.parametrize("solver", ["euler", "midpoint"])
def test_a_committed_prefix_comes_out_exactly_and_the_rest_is_still_sampled(solver):
    head = _head(solver=solver).eval()
    cond = torch.randn(2, 5)
    prefix = torch.rand(2, 3, 2) - 0.5
    out = head.sample(cond, _gen(2), num_inference_steps=4, prefix=prefix)
    torch.testing.assert_close(out[:, :3], prefix, atol=0, rtol=0)
    free = head.sample(cond, _gen(2), num_inference_steps=4)
    assert not torch.allclose(out[:, 3:], free[:, 3:])  # the rest is conditioned on what was committed
    torch.testing.assert_close(head.sample(cond, _gen(2), num_inference_steps=4, prefix=prefix[:, :0]), free)


def test_bf16_autocast_samples_close_to_fp32():
    head = _head().eval()
    cond = torch.randn(2, 5)
    ref = head.sample(cond, _gen(), num_inference_steps=2)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = head.sample(cond, _gen(), num_inference_steps=2)
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, ref, atol=0.05, rtol=0.05)


@pytest.mark.parametrize("steps", [1, 2])
def test_learns_a_conditional_trajectory_in_one_or_two_steps(steps):
    """Two conditioning codes, two opposite trajectories: after training, one or two Euler steps reproduce each."""
    torch.manual_seed(0)
    head = FlowUnetHead(FlowUnetParams(down_dims=[32, 64]), action_dim=2, horizon=8, cond_dim=4)
    t = torch.linspace(0, 1, 8)
    one = torch.stack([0.8 * torch.sin(3 * t), 0.5 - t], dim=-1)
    targets = torch.stack([one, -one])
    conds = torch.eye(2, 4)

    def sampled_mse() -> float:
        out = head.sample(conds.repeat(8, 1), _gen(1), num_inference_steps=steps)
        return float(((out - targets.repeat(8, 1, 1)) ** 2).mean())

    untrained = sampled_mse()
    opt = torch.optim.AdamW(head.parameters(), lr=2e-3)
    lr = torch.optim.lr_scheduler.CosineAnnealingLR(opt, 300)
    for _ in range(300):
        idx = torch.randint(0, 2, (32,))
        loss = head.compute_loss(conds[idx], targets[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        lr.step()
    trained = sampled_mse()
    cond_blind = float((targets**2).mean())  # the best answer that ignores the conditioning
    assert trained < 0.2 * untrained and trained < 0.3 * cond_blind, (untrained, trained, cond_blind)
