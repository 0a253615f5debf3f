"""Audio memories: a component kind of its own; `none` is today's policy; the runner's step-by-step state equals
the training windows' unroll; after the sound stops the memory still tells left from right, the window cannot."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers import synthetic_store, tiny_spec
from soundact.policy import ObservationError, SoundActPolicy
from soundact.registry import registry
from soundact.specs import SpecError, load_spec

RATE_IN, RATE, CONTROL = 48000, 16000, 20.0
BLOCK = int(RATE_IN / CONTROL)


def memory_spec(name="bearing_latch", base="ours", **params):
    return load_spec(tiny_spec(base).model_dump(), {"memory": {"name": name, "params": params}})


def fitted(spec, seed=0):
    torch.manual_seed(seed)
    policy = SoundActPolicy(spec)
    policy.normalizer.fit({"state": torch.randn(32, 4), "action": 0.01 * torch.randn(32, 3)})
    return policy.eval()


def stereo_tone(seconds, left_gain, right_gain, rate=RATE_IN, freq=3000.0, seed=0):
    t = np.arange(int(seconds * rate)) / rate
    tone = np.sin(2 * np.pi * freq * t)
    noise = 1e-4 * np.random.default_rng(seed).standard_normal((2, t.size))
    return (np.stack([left_gain * tone, right_gain * tone]) + noise).astype(np.float32)


def test_the_memory_kind_lists_the_built_ins():
    assert {"none", "bearing_latch", "gru"} <= set(registry("memory").names())


def test_memory_none_is_the_policy_without_a_memory():
    plain, none = tiny_spec("ours"), memory_spec("none")
    a, b = fitted(plain), fitted(none)
    assert b.memory is None
    sa, sb = a.state_dict(), b.state_dict()
    assert list(sa) == list(sb) and all(torch.equal(sa[k], sb[k]) for k in sa)
    g = torch.Generator().manual_seed(1)
    o = plain.observation
    obs = {"image": torch.rand(2, o.n_obs_steps, 3, o.image_size, o.image_size, generator=g),
           "state": torch.randn(2, o.n_obs_steps, 4, generator=g),
           "audio": 0.1 * torch.randn(2, 2, o.audio_samples, generator=g)}
    out_a = a.predict_action_chunk(obs, generator=torch.Generator().manual_seed(3))
    out_b = b.predict_action_chunk(obs, generator=torch.Generator().manual_seed(3))
    assert torch.equal(out_a, out_b)  # the same process: bit for bit


@pytest.mark.parametrize("name, params", [("bearing_latch", {}), ("gru", {}), ("oracle_latch", {}),
                                          ("oracle_latch", {"cue": "lateral"})])
def test_scan_equals_stepping(name, params):
    """Every built-in's scan (a closed form for the latches) is its step taken H times, from any state."""
    torch.manual_seed(0)
    memory = fitted(memory_spec(name, **params)).memory
    feats, poses = torch.randn(3, 30, memory.n_features), torch.randn(3, 30, 3)
    feats[:, :, 0] = torch.where(torch.rand(3, 30) < 0.5, -0.3, -1.5)  # some steps loud, some silent
    feats[2, 20:, 0] = -1.5  # and one that falls silent for the last ten: the age must count them
    mask = torch.ones(3, 30, dtype=torch.bool)
    mask[0, :12] = False  # left-padded: the episode started 12 steps into this history
    state = memory.initial_state(3)
    for k in range(30):
        new = memory.step(state, feats[:, k], poses[:, k])
        state = torch.where(mask[:, k, None], new, state)
    close = {"rtol": 2e-5, "atol": 1e-5}  # the latch's closed form sums in another order than stepping (fp32)
    torch.testing.assert_close(memory.scan(feats, poses, mask), state, **close)
    # from a given state: the first k steps, then the rest from there (a runner scans each chunk's steps); at
    # k = 20 the third row hears nothing after the split, so its state is only aged
    for k in (17, 20):
        first = memory.scan(feats[:, :k], poses[:, :k], mask[:, :k])
        rest = memory.scan(feats[:, k:], poses[:, k:], mask[:, k:], state=first)
        torch.testing.assert_close(rest, state, **close)
    one = memory.initial_state(1)
    for k in range(12, 30):
        one = memory.step(one, feats[:1, k], poses[:1, k])
    torch.testing.assert_close(state[:1], one)


@pytest.mark.parametrize("side, gains", [("left", (0.6, 0.15)), ("right", (0.15, 0.6))])
def test_after_the_sound_stops_the_memory_tells_the_side_and_the_window_cannot(side, gains):
    """The claim at toy scale: 0.5 s of an alarm tone from one side, then 3 s of silence (longer than the 2 s
    window). The latched bearing still says which side; the window's own features are those of silence."""
    from soundact.runtime import PolicyRunner

    policy = fitted(memory_spec("bearing_latch"))
    runner = PolicyRunner(policy, audio_rate=RATE_IN)
    sound = np.concatenate([stereo_tone(0.5, *gains), stereo_tone(3.0, 0.0, 0.0, seed=1)], axis=1)
    state = np.array([0.42, 0.0, 0.25, 0.0], np.float32)
    for k in range(sound.shape[1] // BLOCK):
        runner._push({"image": np.zeros((40, 40, 3), np.uint8), "state": state,
                      "audio": sound[:, k * BLOCK:(k + 1) * BLOCK]}, None)
    mem = policy.memory
    summary = mem.summary(runner.memory_state, torch.from_numpy(state[None, :3]))[0]
    assert summary[0] == 1.0  # heard
    assert (summary[1] > 0.2) if side == "left" else (summary[1] < -0.2)  # the latched level difference, in dB / 20
    assert summary[-1] > 0.25  # and it knows that was 2.5 s and more ago
    window = runner.audio.window()  # the last 2 s: silence
    frames = window[None, :, -mem.frame:]
    assert abs(float(mem.step_features(frames)[0, 1])) < 0.05  # no level difference left to hear


@pytest.mark.parametrize("side, gains", [("left", (0.6, 0.15)), ("right", (0.15, 0.6))])
def test_a_quieter_tail_from_the_other_side_does_not_flip_the_latch(side, gains):
    """A room answers a sound with a tail 20-30 dB down, from everywhere. Here 0.5 s of the alarm from one side,
    then 0.4 s of it 20 dB quieter and from the other side (a far wall's echo, the worst case), then silence: the
    latch must still say the first side, since the direct sound is 100x the power of what follows it. (A latch
    that follows the newest heard steps says the echo's side.)"""
    memory = fitted(memory_spec("bearing_latch")).memory
    echo = (0.1 * gains[1], 0.1 * gains[0])  # the other side, 20 dB down
    sound = np.concatenate([stereo_tone(0.5, *gains), stereo_tone(0.4, *echo, seed=2),
                            stereo_tone(1.0, 0.0, 0.0, seed=1)], axis=1)
    audio = torch.from_numpy(sound)[:, ::3].contiguous()  # to 16 kHz: the tone is far below the new Nyquist
    ends = torch.arange(1, sound.shape[1] // BLOCK + 1) * (BLOCK // 3)
    feats = memory.episode_features(audio, ends)
    tail = feats[11:18]  # the steps whose frame holds only the echo: heard, and from the other side
    assert (tail[:, 0] * 60 > memory.params.threshold_db).all()
    assert ((tail[:, 1] < 0) if side == "left" else (tail[:, 1] > 0)).all()
    state = memory.scan(feats[None], torch.zeros(1, len(feats), 3), torch.ones(1, len(feats), dtype=torch.bool))
    _, cues, _ = memory.estimate(state)
    assert (cues[0, 0] > 0.2) if side == "left" else (cues[0, 0] < -0.2)


def test_the_runner_carries_the_state_across_chunks_and_resets_it(tmp_path):
    from soundact.runtime import AsyncPolicyRunner, PolicyRunner

    policy = fitted(memory_spec("bearing_latch"))
    for cls in (PolicyRunner, AsyncPolicyRunner):
        runner = cls(policy, audio_rate=RATE_IN, n_action_steps=2)
        try:
            state = np.array([0.42, 0.0, 0.25, 0.0], np.float32)
            loud = stereo_tone(0.05, 0.6, 0.1)
            for _ in range(6):
                runner.select_action({"image": np.zeros((40, 40, 3), np.uint8), "state": state, "audio": loud})
            heard = policy.memory.estimate(runner.memory_state)[0]
            assert heard[0, 0] == 1.0 and runner.memory_state[0, 0] > 0 and runner.chunks_predicted >= 2
            runner.reset()
            assert torch.equal(runner.memory_state, policy.memory.initial_state(1))
        finally:
            if isinstance(runner, AsyncPolicyRunner):
                runner.close()


QUEUED = [("bearing_latch", {}, None), ("gru", {}, None),
          ("oracle_latch", {"cue": "lateral"}, {"clock_xy": (0.55, 0.3)})]


@pytest.mark.parametrize("name, params, privileged", QUEUED)
@pytest.mark.parametrize("read_every", [1, 8, None])
def test_the_runner_s_queued_steps_equal_stepping_at_every_step(name, params, privileged, read_every):
    """The runner queues the memory's steps and runs them when its state is read (one resampling, one batch of
    features, one scan): the state must be what stepping at every observation gives, read at every step, once a
    chunk, or never for 6 s (longer than the 3 s buffer: the runner must run the queue before the audio is gone).
    The reference resamples each step's own tail of the raw stream, as the runner did before it queued."""
    import torchaudio

    from soundact.runtime import PolicyRunner

    policy = fitted(memory_spec(name, **params))
    memory = policy.memory
    runner = PolicyRunner(policy, audio_rate=RATE_IN)
    runner.reset(privileged=privileged)
    sound = np.concatenate([stereo_tone(0.7, 0.6, 0.15), stereo_tone(0.3, 0.1, 0.5, seed=3),
                            stereo_tone(5.0, 0.0, 0.0, seed=1)], axis=1)
    stream = np.zeros((2, 0), np.float32)
    need = runner.audio.tail_input_samples(memory.frame)
    expected = memory.initial_state(1)
    resample = torchaudio.transforms.Resample(RATE_IN, RATE)  # the runner's resampler, on a tail cut here
    close = {"rtol": 2e-5, "atol": 1e-5}  # batched against one at a time: the last bits of fp32 sums
    rng = np.random.default_rng(0)
    for k in range(sound.shape[1] // BLOCK):
        state = np.array([0.42, 0.01 * k, 0.25, 0.0], np.float32) + rng.normal(0, 0.002, 4).astype(np.float32)
        block = sound[:, k * BLOCK:(k + 1) * BLOCK]
        runner._push({"image": np.zeros((40, 40, 3), np.uint8), "state": state, "audio": block}, None)
        stream = np.concatenate([stream, block], axis=1)
        tail = np.pad(stream, ((0, 0), (max(0, need - stream.shape[1]), 0)))[:, -need:]
        frame = resample(torch.from_numpy(tail))[None, :2, -memory.frame:]
        features = memory.step_features(frame, privileged)
        expected = memory.step(expected, features, torch.from_numpy(state[None, :3]))
        if read_every and k % read_every == 0:
            torch.testing.assert_close(runner.memory_state, expected, **close)
    assert len(runner._memory_pending) < sound.shape[1] // BLOCK  # a 6 s queue would have lost its audio
    torch.testing.assert_close(runner.memory_state, expected, **close)
    assert not runner._memory_pending


def test_reset_drops_the_queued_steps():
    from soundact.runtime import PolicyRunner

    policy = fitted(memory_spec("bearing_latch"))
    runner = PolicyRunner(policy, audio_rate=RATE_IN)
    state = np.array([0.42, 0.0, 0.25, 0.0], np.float32)
    for _ in range(5):
        runner._push({"image": np.zeros((40, 40, 3), np.uint8), "state": state, "audio": stereo_tone(0.05, 0.6, 0.1)},
                     None)
    assert len(runner._memory_pending) == 5
    runner.reset()  # without reading the state first: the last episode's steps must not reach the new one
    assert not runner._memory_pending and runner.audio.written == 0
    assert torch.equal(runner.memory_state, policy.memory.initial_state(1))


def test_a_new_episode_without_reset_is_refused_and_changes_nothing():
    from soundact.runtime import PolicyRunner

    runner = PolicyRunner(fitted(memory_spec("gru")), audio_rate=RATE_IN)
    obs = {"image": np.zeros((40, 40, 3), np.uint8), "state": np.array([0.42, 0.0, 0.25, 0.0], np.float32),
           "audio": stereo_tone(0.05, 0.5, 0.5)}
    runner.select_action(obs)
    before = runner.memory_state.clone()
    with pytest.raises(ObservationError, match=r"moved 0\.50 m since the last step .*Call reset\(\) first"):
        runner.select_action({**obs, "state": np.array([0.42, 0.5, 0.25, 0.0], np.float32)})
    assert torch.equal(runner.memory_state, before) and runner.steps == 1


def test_bad_memory_specs_and_a_policy_called_without_its_state():
    with pytest.raises(SpecError, match="memory: needs an audio_encoder"):
        SoundActPolicy(memory_spec("bearing_latch", base="vision_only"))
    mono = load_spec(memory_spec("gru").model_dump(), {"observation": {"audio_channels": 1},
                                                       "replace": {"stft_magnitude": "mono"}})
    with pytest.raises(SpecError, match="needs stereo audio"):
        SoundActPolicy(mono)
    with pytest.raises(SpecError, match="band_hz"):
        SoundActPolicy(memory_spec("gru", band_hz=[2000, 9000]))
    policy = fitted(memory_spec("gru"))
    o = policy.spec.observation
    obs = {"image": torch.rand(1, o.n_obs_steps, 3, o.image_size, o.image_size), "state": torch.randn(1, 2, 4),
           "audio": torch.zeros(1, 2, o.audio_samples)}
    with pytest.raises(ObservationError, match="run it through PolicyRunner"):
        policy.predict_action_chunk(obs)
    with pytest.raises(ObservationError, match=r"'memory_state': expected \[batch, 64\]"):
        policy.predict_action_chunk({**obs, "memory_state": torch.zeros(1, 9)})


def test_training_unrolls_the_memory_over_each_window_s_history(tmp_path):
    from soundact.data.windows import ObservationWindows
    from soundact.train.trainer import train

    data = tmp_path / "ds.zarr"
    synthetic_store(data, episodes=3, steps=12, audio_rate=RATE_IN)
    spec = memory_spec("gru", history_steps=8)
    result = train(spec, data, tmp_path / "run", max_steps=2, progress=False)
    assert result.steps == 2 and np.isfinite(result.final_loss)
    windows = ObservationWindows(data, spec.observation, spec.action)
    windows.attach_memory(result.policy.memory)
    item = windows[3]  # episode 0, step 3: 4 steps of history, 4 of padding
    assert item["history"].shape == (8, 4) and item["history_state"].shape == (8, 4)
    assert item["history_mask"].tolist() == [False] * 4 + [True] * 4


def test_the_runner_s_features_match_the_training_windows(tmp_path):
    """What the memory is fed on the robot equals what it was trained on, for the same recording."""
    from soundact.data.store import EpisodeStore
    from soundact.data.windows import ObservationWindows
    from soundact.runtime import PolicyRunner

    data = tmp_path / "ds.zarr"
    synthetic_store(data, episodes=1, steps=30, audio_rate=RATE_IN)
    policy = fitted(memory_spec("bearing_latch", history_steps=30))
    windows = ObservationWindows(data, policy.spec.observation, policy.spec.action)
    windows.attach_memory(policy.memory)
    trained = windows._episode_features(0)
    ep = EpisodeStore.open(data).episode(0)
    runner = PolicyRunner(policy, audio_rate=RATE_IN)
    fed = []
    for t in range(len(ep)):
        a = ep.audio_index[t - 1] if t else 0
        still = np.array([0.42, 0.0, 0.25, 0.0], np.float32)  # (the store's states are noise; features need none)
        runner._push({"image": ep.image[t], "state": still, "audio": ep.audio[:, a:ep.audio_index[t]]}, None)
        frame = runner.audio.latest(policy.memory.frame)[None, :2]
        fed.append(policy.memory.step_features(frame)[0])
    fed = torch.stack(fed)
    # level and level difference agree to a few hundredths (dB / 60 and / 20) once the frame is inside the episode
    torch.testing.assert_close(fed[2:, :2], trained[2:, :2], atol=0.02, rtol=0)


@pytest.mark.parametrize("name", ["bearing_latch", "gru"])
def test_token_dropout_zeroes_a_fraction_of_the_tokens_in_training_only(name):
    memory = fitted(memory_spec(name, token_dropout=0.4)).memory
    state, pose = torch.rand(2000, memory.state_dim) + 0.5, torch.rand(2000, 3)
    torch.manual_seed(1)
    memory.train()
    zeroed = (memory(state, pose).abs().sum(dim=(1, 2)) == 0).float().mean().item()
    assert 0.35 < zeroed < 0.45
    memory.eval()
    assert (memory(state, pose).abs().sum(dim=(1, 2)) > 0).all()
    plain = fitted(memory_spec(name)).memory.train()
    assert plain.params.token_dropout == 0 and (plain(state, pose).abs().sum(dim=(1, 2)) > 0).all()
    with pytest.raises(SpecError, match="token_dropout"):
        memory_spec(name, token_dropout=1.0)
