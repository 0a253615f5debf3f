"""AsyncPolicyRunner: chunks predicted in the background, elapsed steps dropped, latency and stalls measured."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
import torch
from torch import nn

from helpers import tiny_spec
from soundact.runtime import AsyncPolicyRunner, PolicyRunner


class StepEchoPolicy(nn.Module):
    """A fake policy whose chunk says which step each action is for.

    The observation's state[0] is the control step it was taken at (t); action i of chunk c is
    ``[t + i, c, i]``, so an action executed at step s must read ``s`` in its first value.
    """

    def __init__(self, delay: float = 0.0):
        super().__init__()
        self.spec = tiny_spec("ours")
        self.vision = self.audio = None  # state only: the runner needs nothing else
        self.delay = delay
        self.calls = 0
        self.threads: set[str] = set()

    def predict_action_chunk(self, obs, generator=None):
        self.threads.add(threading.current_thread().name)
        t = float(obs["state"][0, -1, 0])
        c = self.calls
        self.calls += 1
        time.sleep(self.delay)
        h = self.spec.action.horizon
        i = torch.arange(h, dtype=torch.float32)
        return torch.stack([t + i, torch.full((h,), float(c)), i], dim=-1)[None]


def _state_obs(step: int) -> dict:
    return {"state": np.array([step, 0, 0, 0], np.float32)}


def _paced(runner, steps: int, rate: float, obs_of=_state_obs, offset: int = 0):
    """Call select_action once per control period (a step that runs late is not made up for)."""
    actions, durations = [], []
    dt = 1.0 / rate
    for s in range(steps):
        t0 = time.perf_counter()
        actions.append(runner.select_action(obs_of(s + offset)))
        durations.append(time.perf_counter() - t0)
        time.sleep(max(0.0, dt - (time.perf_counter() - t0)))
    return np.array(actions), np.array(durations)


def test_every_action_is_the_one_planned_for_its_step():
    rate, n = 50.0, 8
    policy = StepEchoPolicy(delay=0.04)  # 2 control steps of latency, a quarter of a chunk's 8
    with AsyncPolicyRunner(policy, n_action_steps=n, control_rate=rate, margin_steps=3) as runner:
        actions, _ = _paced(runner, 60, rate)
        stats = runner.stats()
    assert np.array_equal(actions[:, 0], np.arange(60))  # elapsed steps were dropped, no more, no fewer
    chunk_ids = actions[:, 1]
    assert (np.diff(chunk_ids) >= 0).all() and chunk_ids[-1] >= 7  # newer chunks replace the queue's tail
    used = [r for r in stats.records if r.used_from_step is not None]
    assert all(r.dropped_steps == r.used_from_step - r.requested_at_step for r in used)
    assert stats.dropped_steps > 0 and all(r.dropped_steps >= 1 for r in used[1:])  # the worker's chunks arrive late
    assert stats.stalls == 0
    assert policy.threads and "MainThread" not in policy.threads and len(policy.threads) == 1


def test_a_policy_slower_than_a_chunk_stalls_and_the_stalls_are_counted():
    rate, n = 50.0, 4
    policy = StepEchoPolicy(delay=0.12)  # 6 steps of latency for 4-step chunks
    with AsyncPolicyRunner(policy, n_action_steps=n, control_rate=rate) as runner:
        actions, _ = _paced(runner, 30, rate)
        stats = runner.stats()
    assert np.array_equal(actions[:, 0], np.arange(30))  # still the right action for each step
    assert stats.stalls > 0 and stats.stall_wait_s > 0
    assert stats.latency_median_s >= 0.12 and stats.latency_max_s >= stats.latency_median_s
    assert stats.threshold == n - 1  # as early as it can


def test_a_chunk_whose_steps_have_all_passed_is_discarded():
    # n_action_steps = horizon and a request right after each chunk: a chunk that arrives after the whole
    # queue ran out (16 steps later) has nothing left for the present, so a fresh one is predicted
    policy = StepEchoPolicy(delay=0.1)
    with AsyncPolicyRunner(policy, n_action_steps=16, control_rate=50.0, threshold=15) as runner:
        actions = np.array([runner.select_action(_state_obs(s)) for s in range(20)])  # unpaced: far faster than 0.1 s
        stats = runner.stats()
    assert stats.discarded_chunks >= 1 and any(r.used_from_step is None for r in stats.records)
    assert np.array_equal(actions[:, 0], np.arange(20))


def test_threshold_follows_the_measured_latency():
    rate, n = 50.0, 12
    with AsyncPolicyRunner(StepEchoPolicy(delay=0.08), n_action_steps=n, control_rate=rate) as runner:
        _paced(runner, 10, rate)
        k = runner.stats().threshold
        lat = max(r.latency_s for r in runner.records[-runner.latency_window:])
    assert k == min(n - 1, math.ceil(lat * rate) + 1) and k >= 5  # 80 ms = 4 steps, + 1 of margin


def test_reset_waits_for_the_chunk_in_flight_and_forgets_it():
    rate = 50.0
    policy = StepEchoPolicy(delay=0.05)
    with AsyncPolicyRunner(policy, n_action_steps=8, control_rate=rate, threshold=7) as runner:
        _paced(runner, 3, rate)
        assert runner._pending is not None  # a chunk is being predicted
        runner.reset()
        assert runner._pending is None and runner.steps == 0 and not runner.records
        actions, _ = _paced(runner, 12, rate, offset=1000)  # the new episode's steps are 1000, 1001, ...
    assert np.array_equal(actions[:, 0], 1000 + np.arange(12))


def test_the_runner_refuses_bad_settings():
    policy = StepEchoPolicy()
    with pytest.raises(ValueError, match="control_rate must be a positive number of Hz, got 0"):
        AsyncPolicyRunner(policy, control_rate=0)
    with pytest.raises(ValueError, match="threshold must be an int in \\[0, n_action_steps - 1 = 7\\], got 8"):
        AsyncPolicyRunner(policy, n_action_steps=8, threshold=8)
    with pytest.raises(ValueError, match="margin_steps must be an int >= 0"):
        AsyncPolicyRunner(policy, margin_steps=-1)
    runner = AsyncPolicyRunner(policy)
    runner.close()
    with pytest.raises(RuntimeError, match="was closed"):
        runner.select_action(_state_obs(0))


# -- on the simulator, with a real (tiny, random) policy whose forward is slowed down -------------------------

def _delayed(policy, delay: float):
    forward = policy.predict_action_chunk

    def slow(obs, generator=None, **kwargs):
        time.sleep(delay)
        return forward(obs, generator=generator, **kwargs)

    policy.predict_action_chunk = slow
    return policy


def _sim_episode(runner, env, steps: int, rate: float):
    obs, _ = env.reset(seed=0)
    runner.reset()
    durations = []
    for _ in range(steps):
        t0 = time.perf_counter()
        action = runner.select_action(obs)
        durations.append(time.perf_counter() - t0)
        assert action.shape == (3,) and np.isfinite(action).all()
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
        time.sleep(max(0.0, 1.0 / rate - (time.perf_counter() - t0)))
    return np.array(durations)


@pytest.fixture(scope="module")
def env():
    from soundact.sim import RingOffEnv

    e = RingOffEnv(image_size=32)
    yield e
    e.close()


def test_on_the_simulator_async_never_stalls_and_sync_waits_on_chunk_steps(make_policy, env):
    rate, n, delay = 20.0, 8, 0.15  # the sim's control rate; 150 ms < 8 / 20 Hz = 400 ms
    # margin_steps=2: a step more than the default, as this machine is shared and latency jumps while others run
    with AsyncPolicyRunner(_delayed(make_policy(), delay), audio_rate=48000, n_action_steps=n,
                           control_rate=rate, margin_steps=2) as runner:
        durations = _sim_episode(runner, env, 40, rate)
        stats = runner.stats()
    assert len(durations) == 40 and stats.chunks >= 4
    assert stats.stalls == 0  # after the first chunk, the queue never ran dry
    assert durations[0] >= delay  # the first step waits for the first chunk
    assert np.median(durations[1:]) < delay / 3  # later steps do not wait for the policy
    assert stats.latency_median_s >= delay

    sync = PolicyRunner(_delayed(make_policy(), delay), audio_rate=48000, n_action_steps=n)
    durations = _sim_episode(sync, env, 20, rate)
    chunk_steps = np.arange(0, len(durations), n)
    assert (durations[chunk_steps] >= delay).all()  # the loop stalls on every chunk step
    assert sync.stats().stalls == len(chunk_steps) - 1 and sync.stats().latency_median_s >= delay
