"""The step-by-step runner: audio ring buffer, observation history, action queue."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers import tiny_spec
from soundact.policy import SoundActPolicy
from soundact.runtime.audio_buffer import AudioInputError, StereoRingBuffer
from soundact.runtime.runner import PolicyRunner


def test_ring_buffer_keeps_the_last_window_and_zero_pads_the_start():
    buf = StereoRingBuffer(channels=2, input_rate=100, seconds=1.0, output_rate=100)
    ramp = np.arange(150, dtype=np.float32) / 200  # sample k has value k / 200: normalised audio
    block = ramp[None, :30].repeat(2, 0)
    buf.push(block, 100)
    w = buf.window().numpy()
    assert w.shape == (2, 100)
    assert (w[:, :70] == 0).all() and (w[:, 70:] == block).all()
    for k in range(4):  # 120 more samples: the oldest fall out
        buf.push(ramp[None, 30 * (k + 1):30 * (k + 2)].repeat(2, 0), 100)
    assert np.array_equal(buf.window().numpy()[0], ramp[50:150])


def test_ring_buffer_resamples_to_the_policy_rate():
    buf = StereoRingBuffer(channels=2, input_rate=48000, seconds=0.5, output_rate=16000)
    t = np.arange(24000) / 48000
    tone = np.sin(2 * np.pi * 440 * t).astype(np.float32)
    for i in range(0, 24000, 2400):  # fed in 50 ms blocks
        buf.push(np.stack([tone[i:i + 2400], 0.5 * tone[i:i + 2400]]), 48000)
    w = buf.window().numpy()
    assert w.shape == (2, 8000)
    expected = np.sin(2 * np.pi * 440 * np.arange(8000) / 16000)
    assert np.abs(w[0, 200:-200] - expected[200:-200]).max() < 1e-2  # away from the window's edges
    assert np.allclose(w[1], 0.5 * w[0], atol=1e-6)


@pytest.mark.parametrize("block, rate, message", [
    (np.zeros((2, 10)), 44100, "at 44100 Hz, but this buffer was set up for 48000 Hz"),
    (np.zeros((1, 10)), 48000, "expected \\[channels=2, samples\\], got \\[1, 10\\]"),
    (np.full((2, 10), np.nan), 48000, "NaN or Inf"),
])
def test_ring_buffer_refuses_bad_blocks(block, rate, message):
    buf = StereoRingBuffer(channels=2, input_rate=48000, seconds=1.0, output_rate=16000)
    with pytest.raises(AudioInputError, match=message):
        buf.push(block, rate)


def _runner(n_action_steps=None):
    spec = tiny_spec("ours")
    policy = SoundActPolicy(spec)
    policy.normalizer.fit({"state": torch.randn(32, 4), "action": 0.01 * torch.randn(32, 3)})
    return PolicyRunner(policy, audio_rate=48000, n_action_steps=n_action_steps), spec


def _obs(step):
    rng = np.random.default_rng(step)
    return {"image": rng.integers(0, 255, (40, 40, 3), dtype=np.uint8),
            "state": rng.standard_normal(4).astype(np.float32),
            "audio": 0.1 * rng.standard_normal((2, 2400)).astype(np.float32)}


def test_runner_predicts_a_new_chunk_only_when_the_queue_runs_out():
    runner, spec = _runner(n_action_steps=3)
    actions = [runner.select_action(_obs(i)) for i in range(7)]
    assert runner.chunks_predicted == 3  # steps 0, 3, 6
    assert all(a.shape == (3,) and np.isfinite(a).all() for a in actions)


def test_runner_is_deterministic_under_its_seed_and_reset():
    runner, _ = _runner()
    first = [runner.select_action(_obs(i)) for i in range(3)]
    runner.reset()
    again = [runner.select_action(_obs(i)) for i in range(3)]
    assert all(np.array_equal(a, b) for a, b in zip(first, again))


def test_runner_fills_the_history_with_the_first_observation():
    runner, spec = _runner()
    runner._push(_obs(0), 48000)
    batch = runner.observation_batch()
    assert batch["image"].shape == (1, 2, 3, spec.observation.image_size, spec.observation.image_size)
    assert torch.equal(batch["state"][0, 0], batch["state"][0, 1])
    assert torch.equal(batch["image"][0, 0], batch["image"][0, 1])


def test_runner_rejects_the_wrong_state_and_steps():
    runner, _ = _runner()
    with pytest.raises(ValueError, match="expected \\[4\\], got \\[3\\]"):
        runner.select_action(dict(_obs(0), state=np.zeros(3, dtype=np.float32)))
    with pytest.raises(ValueError, match="n_action_steps must be in \\[1, 16\\]"):
        _runner(n_action_steps=17)
