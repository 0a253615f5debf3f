"""Real-time chunking in AsyncPolicyRunner: the next chunk is handed the actions already committed (the one executed at
its request's step and the queue behind it), the delay is counted in control steps, the switch to the new chunk
lands inside what it was given, and it can be turned off; the heads keep a given prefix exactly."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from helpers import tiny_spec
from soundact.policy import ObservationError, PolicyConfigError, SoundActPolicy
from soundact.runtime import AsyncPolicyRunner
from soundact.runtime.async_runner import soft_mask
from soundact.specs import load_spec


class PrefixEchoPolicy(nn.Module):
    """A fake policy that continues whatever prefix it is given: action i of chunk c is the prefix's i-th where
    there is one, else ``[t + i, c, i]`` (t: the observation's step, in state[0])."""

    takes_prefix = True

    def __init__(self):
        super().__init__()
        self.spec = tiny_spec("ours")
        self.vision = self.audio = None
        self.calls = 0
        self.prefixes: list[np.ndarray | None] = []
        self.weights: list[np.ndarray | None] = []

    def predict_action_chunk(self, obs, generator=None, prefix=None, prefix_weight=None):
        t = float(obs["state"][0, -1, 0])
        h = self.spec.action.horizon
        i = torch.arange(h, dtype=torch.float32)
        chunk = torch.stack([t + i, torch.full((h,), float(self.calls)), i], dim=-1)
        self.calls += 1
        self.prefixes.append(None if prefix is None else prefix[0].numpy().copy())
        self.weights.append(None if prefix_weight is None else prefix_weight.numpy().copy())
        if prefix is not None:
            chunk[: prefix.shape[1]] = prefix[0]
        return chunk[None]


def _obs(step):
    return {"state": np.array([step, 0, 0, 0], np.float32)}


def _run(runner, steps):
    return np.array([runner.select_action(_obs(s)) for s in range(steps)])


def test_each_request_is_handed_what_is_committed_and_the_switch_is_inside_it():
    policy = PrefixEchoPolicy()
    n, delay = 8, 3
    with AsyncPolicyRunner(policy, n_action_steps=n, delay_steps=delay) as runner:
        assert runner.rtc_mask == "hard"  # the default
        assert runner.real_time_chunking and runner.stats().threshold == delay + 1
        actions = _run(runner, 60)
        records = [r for r in runner.records if r.used_from_step is not None]
    # the first chunk is free; every later one was given the committed actions, as many as the queue + 1
    assert policy.prefixes[0] is None
    for prefix in policy.prefixes[1:]:
        assert prefix is not None and len(prefix) == delay + 2
    for r in records[1:]:
        assert r.committed_steps == delay + 2
        assert r.used_from_step - r.requested_at_step == delay  # taken exactly delay_steps after its request
        assert r.dropped_steps < r.committed_steps  # the switch lands inside what it was given
    # so every executed action is the first chunk's plan, continued: the step counter never jumps
    assert np.array_equal(actions[:, 0], np.arange(60))


def test_the_soft_mask_also_hands_the_previous_plan_beyond_the_queue_with_falling_weights():
    policy = PrefixEchoPolicy()
    n, delay, horizon = 8, 3, 16
    with AsyncPolicyRunner(policy, n_action_steps=n, delay_steps=delay, rtc_mask="soft") as runner:
        actions = _run(runner, 60)
        records = [r for r in runner.records if r.used_from_step is not None]
    committed = delay + 2  # the executed action and the queue behind it
    # a chunk used from its step `delay` plans horizon - delay - n steps beyond the queue (the first chunk, used
    # from its step 0, one `delay` more)
    guided = horizon - delay - n
    assert records[1].guided_steps == guided + delay
    for prefix, weight in zip(policy.prefixes[2:], policy.weights[2:]):
        assert prefix is not None and len(prefix) == committed + guided
        assert weight is not None and weight[:committed].tolist() == [1.0] * committed
        soft = weight[committed:]
        assert len(soft) == guided and (np.diff(soft) < 0).all() and soft.min() > 0 and soft.max() < 1
        np.testing.assert_allclose(soft, soft_mask(guided))
    for r in records[2:]:
        assert (r.committed_steps, r.guided_steps) == (committed, guided)
    # what was handed over is the previous chunk's own plan: the echoed step counter still never jumps
    assert np.array_equal(actions[:, 0], np.arange(60))


def test_the_soft_mask_falls_from_near_one_to_near_zero():
    assert soft_mask(0).shape == (0,)
    w = soft_mask(5)
    assert (np.diff(w) < 0).all() and 0.6 < w[0] < 1 and 0 < w[-1] < 0.05
    assert 0.9 < soft_mask(40)[0] < 1  # the longer the plan, the nearer 1 its first step
    c = 5 / 6
    assert w[0] == pytest.approx(c * (np.exp(c) - 1) / (np.e - 1))


def test_without_it_the_next_chunk_is_sampled_blind_and_the_plan_jumps():
    policy = PrefixEchoPolicy()
    with AsyncPolicyRunner(policy, n_action_steps=8, delay_steps=3, real_time_chunking=False) as runner:
        _run(runner, 40)
    assert all(p is None for p in policy.prefixes) and policy.calls > 3


def test_the_delay_is_counted_in_steps_even_when_the_chunk_is_ready_at_once():
    policy = PrefixEchoPolicy()  # no sleep: every chunk is ready long before its step
    with AsyncPolicyRunner(policy, n_action_steps=8, delay_steps=5, threshold=6) as runner:
        _run(runner, 50)
        used = [r for r in runner.records if r.used_from_step is not None][1:]
    assert used and all(r.used_from_step - r.requested_at_step == 5 for r in used)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match=r"delay_steps must be an int in \[0, horizon = 16\], got 17"):
        AsyncPolicyRunner(PrefixEchoPolicy(), delay_steps=17)
    mlp = SoundActPolicy(load_spec(tiny_spec("ours").model_dump(), {"head": {"name": "mlp", "params": {}}}))
    with pytest.raises(ValueError, match="real_time_chunking needs a head that can continue committed actions"):
        AsyncPolicyRunner(mlp, real_time_chunking=True)
    runner = AsyncPolicyRunner(mlp)  # by default: off where the head cannot
    assert not runner.real_time_chunking
    runner.close()
    with pytest.raises(ValueError, match=r"rtc_mask must be one of \['hard', 'soft'\], got 'gentle'"):
        AsyncPolicyRunner(PrefixEchoPolicy(), rtc_mask="gentle")


def _fitted(head):
    spec = load_spec(tiny_spec("ours").model_dump(), {"head": head})
    torch.manual_seed(0)
    policy = SoundActPolicy(spec)
    policy.normalizer.fit({"state": torch.randn(32, 4), "action": 0.01 * torch.randn(32, 3)})
    return policy.eval()


@pytest.mark.parametrize("head", [
    {"name": "flow_unet", "params": {"down_dims": [16, 32], "n_groups": 4, "step_embed_dim": 16}},
    {"name": "diffusion_unet", "params": {"down_dims": [16, 32], "n_groups": 4, "step_embed_dim": 16,
                                          "num_inference_steps": 4}},
])
def test_a_policy_keeps_the_committed_actions_and_conditions_the_rest_on_them(head):
    policy = _fitted(head)
    o = policy.spec.observation
    obs = {"image": torch.rand(1, o.n_obs_steps, 3, o.image_size, o.image_size),
           "state": torch.randn(1, o.n_obs_steps, o.state_dim),
           "audio": 0.1 * torch.randn(1, o.audio_channels, o.audio_samples)}
    prefix = 0.01 * torch.randn(1, 5, 3)
    gen = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    with torch.no_grad():
        out = policy.predict_action_chunk(obs, gen(), prefix=prefix)
        free = policy.predict_action_chunk(obs, gen())
    torch.testing.assert_close(out[:, :5], prefix, atol=1e-6, rtol=1e-5)  # through the normaliser and back
    assert not torch.allclose(out[:, 5:], free[:, 5:])
    with torch.no_grad():  # soft weights reach the head through the policy; a bad one is the caller's error
        soft = policy.predict_action_chunk(obs, gen(), prefix=prefix, prefix_weight=torch.tensor([1, 1, .5, .3, .1]))
    torch.testing.assert_close(soft[:, :2], prefix[:, :2], atol=1e-6, rtol=1e-5)
    assert not torch.allclose(soft[:, 2:5], out[:, 2:5])
    with pytest.raises(ObservationError, match=r"prefix_weight: expected \[d=5\] weights in \[0, 1\]"):
        policy.predict_action_chunk(obs, gen(), prefix=prefix, prefix_weight=torch.full((5,), 2.0))
    with pytest.raises(ObservationError, match="prefix_weight was given without a prefix"):
        policy.predict_action_chunk(obs, gen(), prefix_weight=torch.ones(5))


def test_a_head_that_cannot_inpaint_refuses_a_prefix():
    policy = _fitted({"name": "mlp", "params": {}})
    o = policy.spec.observation
    obs = {"image": torch.rand(1, o.n_obs_steps, 3, o.image_size, o.image_size),
           "state": torch.randn(1, o.n_obs_steps, o.state_dim),
           "audio": torch.zeros(1, o.audio_channels, o.audio_samples)}
    with pytest.raises(PolicyConfigError, match="the mlp head cannot continue a committed prefix"):
        policy.predict_action_chunk(obs, prefix=torch.zeros(1, 2, 3))
