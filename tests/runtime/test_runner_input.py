"""PolicyRunner takes an observation whole or not at all, and never returns a NaN action."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from soundact.runtime import AsyncPolicyRunner, ObservationError, PolicyRunner, UnsafeActionError


def _state_of(runner):
    """Everything an observation can change, as plain arrays."""
    return (runner.steps, len(runner._states), len(runner._images), runner.audio.snapshot(),
            [s.copy() for s in runner._states], runner.audio._filled)


def _same(a, b):
    return a[0] == b[0] and a[1] == b[1] and a[2] == b[2] and np.array_equal(a[3], b[3]) \
        and all(np.array_equal(x, y) for x, y in zip(a[4], b[4])) and a[5] == b[5]


def _bad(obs, **changes):
    out = dict(obs)
    for k, v in changes.items():
        if v is None:
            out.pop(k)
        else:
            out[k] = v
    return out


BAD_OBSERVATIONS = [
    ({"state": np.zeros(3, np.float32)}, "'state': expected \\[4\\], got \\[3\\]"),
    ({"state": np.array([0, 0, np.nan, 0], np.float32)}, "'state' contains NaN or Inf"),
    ({"state": np.array(["a", "b", "c", "d"])}, "'state': expected \\[4\\] numbers, got dtype <U1"),
    ({"state": None}, "observation has no 'state'"),
    ({"image": None}, "sees images, but the observation has no 'image'"),
    ({"image": np.random.default_rng(0).random((40, 40, 3)).astype(np.float32)},
     "expected uint8 .* got dtype float32; pass uint8 .* seen as black"),
    ({"image": np.zeros((40, 40), np.uint8)}, "expected uint8 \\[H, W, 3\\] RGB, got shape \\[40, 40\\]"),
    ({"image": np.zeros((3, 40, 40), np.uint8)}, "got shape \\[3, 40, 40\\]"),
    ({"image": np.zeros((24, 24, 3), np.uint8)}, "differs from the previous frame's \\[40, 40, 3\\]"),
    ({"audio": None}, "hears audio, but the observation has no 'audio'"),
    ({"audio": np.zeros((2, 2400), np.complex64)}, "complex"),
    ({"audio": np.full((2, 2400), 20000, np.float32)}, "not normalised audio"),
    ({"audio": np.zeros((1, 2400), np.float32)}, "expected \\[channels=2, samples\\], got \\[1, 2400\\]"),
]


@pytest.mark.parametrize("changes, message", BAD_OBSERVATIONS)
@pytest.mark.parametrize("runner_cls", [PolicyRunner, AsyncPolicyRunner])
def test_a_refused_observation_changes_nothing(make_policy, make_obs, runner_cls, changes, message):
    runner = runner_cls(make_policy(), audio_rate=48000)
    try:
        runner.select_action(make_obs(0))  # a valid first step: histories and audio are filled
        before = _state_of(runner)
        obs = make_obs(1)
        obs["audio"] = np.full((2, 2400), 0.3, np.float32)  # a distinctive block that must not get in
        with pytest.raises(ObservationError, match=message):
            runner.select_action(_bad(obs, **changes))
        assert _same(before, _state_of(runner))
        runner.select_action(make_obs(2))  # and the runner goes on as if the bad step never happened
        assert runner.steps == 2
    finally:
        if isinstance(runner, AsyncPolicyRunner):
            runner.close()


def test_the_first_observation_refused_leaves_the_runner_empty(make_policy, make_obs):
    runner = PolicyRunner(make_policy())
    with pytest.raises(ObservationError, match="'state'"):
        runner.select_action(_bad(make_obs(0), state=np.zeros(5, np.float32)))
    assert runner.steps == 0 and not runner._states and runner.audio._filled == 0


def test_observation_must_be_a_mapping(make_policy):
    with pytest.raises(ObservationError, match="must be a dict .* got list"):
        PolicyRunner(make_policy()).select_action([1, 2, 3])


@pytest.mark.parametrize("rate", [0, -48000, float("nan")])
def test_runner_refuses_a_non_positive_audio_rate(make_policy, make_obs, rate):
    with pytest.raises(ValueError, match="audio_rate must be a positive finite number"):
        PolicyRunner(make_policy(), audio_rate=rate)
    runner = PolicyRunner(make_policy())
    with pytest.raises(ObservationError, match="sample rate must be a positive finite number"):
        runner.select_action(make_obs(0), audio_rate=rate)
    assert runner.steps == 0


@pytest.mark.parametrize("n", [0, -1, 17, 2.5, True])
def test_runner_refuses_bad_n_action_steps(make_policy, n):
    from soundact.runtime.errors import RunnerConfigError

    # a SoundactError (the CLI prints it in one line), still a ValueError for older handlers
    with pytest.raises(RunnerConfigError, match="n_action_steps must be in \\[1, 16\\]"):
        PolicyRunner(make_policy(), n_action_steps=n)


def test_a_policy_without_vision_or_audio_ignores_that_modality(make_policy, make_obs):
    audio_only = PolicyRunner(make_policy("audio_only"))
    a = audio_only.select_action(_bad(make_obs(0), image=np.zeros((5, 5), np.float32)))  # not its input: ignored
    assert a.shape == (3,)
    vision_only = PolicyRunner(make_policy("vision_only"))
    assert vision_only.select_action(_bad(make_obs(0), audio=None)).shape == (3,)
    with pytest.raises(ObservationError, match="hears audio"):
        audio_only.select_action(_bad(make_obs(1), audio=None))


def test_the_image_is_copied_when_taken(make_policy, make_obs):
    runner = PolicyRunner(make_policy(), n_action_steps=4)
    obs = make_obs(0)
    runner.select_action(obs)
    before = runner.observation_batch()["image"].clone()
    obs["image"][:] = 0  # a camera driver reusing its buffer
    obs["state"][:] = 99
    assert torch.equal(runner.observation_batch()["image"], before)
    assert runner.observation_batch()["state"].abs().max() < 99


def _nan_policy(make_policy):
    policy = make_policy()
    with torch.no_grad():
        next(policy.head.parameters()).fill_(float("nan"))  # as a checkpoint with NaN weights would load
    return policy


@pytest.mark.parametrize("runner_cls", [PolicyRunner, AsyncPolicyRunner])
def test_a_nan_chunk_is_refused_and_never_returned(make_policy, make_obs, runner_cls):
    runner = runner_cls(_nan_policy(make_policy))
    try:
        for step in range(3):  # every try: the arm is never handed an action
            with pytest.raises(UnsafeActionError, match="NaN/Inf actions at steps \\[0, 1, .*nothing was sent"):
                runner.select_action(make_obs(step))
            assert not runner._actions
    finally:
        if isinstance(runner, AsyncPolicyRunner):
            runner.close()


def test_a_chunk_of_the_wrong_shape_is_refused(make_policy, make_obs, monkeypatch):
    policy = make_policy()
    monkeypatch.setattr(policy, "predict_action_chunk", lambda obs, generator=None: torch.zeros(1, 16, 2))
    with pytest.raises(UnsafeActionError, match="predicted shape \\[16, 2\\], expected \\[16, 3\\]"):
        PolicyRunner(policy).select_action(make_obs(0))



def _shifted_head(policy, normalised: float):
    """Make the head predict ``normalised`` (in the normaliser's [-1, 1] space) for every action."""
    def predict(batch, generator=None):
        shape = (batch["state"].shape[0], policy.spec.action.horizon, policy.spec.action.dim)
        return policy.normalizer.unnormalize("action", torch.full(shape, normalised))

    policy.predict_action_chunk = predict
    return policy


@pytest.mark.parametrize("runner_cls", [PolicyRunner, AsyncPolicyRunner])
def test_an_action_far_outside_the_trained_range_is_refused(make_policy, make_obs, runner_cls):
    from soundact.runtime.runner import ACTION_MARGIN

    policy = make_policy()
    lo, hi = (policy.normalizer.action_min.numpy(), policy.normalizer.action_max.numpy())
    runner = runner_cls(_shifted_head(policy, 1.0 + 2 * ACTION_MARGIN + 0.2))  # 10 % of the range past the band
    try:
        with pytest.raises(UnsafeActionError, match=r"step 0 predicts action\[0\] = .*outside \[.*\] \(the trained "
                                                    r"range widened by 25% each side\); 8 of the 8 steps to run"):
            runner.select_action(make_obs(0))
        assert not runner._actions
    finally:
        if isinstance(runner, AsyncPolicyRunner):
            runner.close()
    # inside the band (the range itself, and a little past it) passes unchanged
    for normalised in (1.0, -1.0, 1.0 + ACTION_MARGIN):
        a = PolicyRunner(_shifted_head(make_policy(), normalised)).select_action(make_obs(0))
        want = (hi + lo) / 2 + normalised * (hi - lo) / 2
        np.testing.assert_allclose(a, want, rtol=1e-5, atol=1e-7)


def test_the_real_sampler_stays_inside_the_band(make_policy, make_obs):
    runner = PolicyRunner(make_policy())  # random weights: the clipped sampler keeps to the fitted range
    lo, hi = runner.action_bounds
    for step in range(3):
        a = runner.select_action(make_obs(step))
        assert ((a >= lo) & (a <= hi)).all()


def test_only_the_steps_that_will_run_are_judged(make_policy, make_obs):
    """The far end of a chunk (past n_action_steps) never runs: an outlier there is no reason to stop the arm."""
    policy = make_policy()

    def predict(batch, generator=None):
        x = torch.zeros(batch["state"].shape[0], policy.spec.action.horizon, policy.spec.action.dim)
        x[:, -1] = 5.0  # the last of 16 steps, far out of the band; the first 8 are at the range's centre
        return policy.normalizer.unnormalize("action", x)

    policy.predict_action_chunk = predict
    runner = PolicyRunner(policy, n_action_steps=8)
    for step in range(8):
        assert np.isfinite(runner.select_action(make_obs(step))).all()
    with pytest.raises(UnsafeActionError, match=r"step 15 predicts"):
        PolicyRunner(policy, n_action_steps=16).select_action(make_obs(0))


# -- absurd but finite input, settings checked first, a closed runner, the policy's own setters ------------------
@pytest.mark.parametrize("value", [1e30, -3e7])
def test_a_state_beyond_any_unit_is_refused_and_changes_nothing(make_policy, make_obs, value):
    runner = PolicyRunner(make_policy())
    runner.select_action(make_obs(0))
    before = _state_of(runner)
    state = make_obs(1)["state"].copy()
    state[2] = value
    with pytest.raises(ObservationError, match=r"observation 'state' has a value of .*beyond \+-1e\+06"):
        runner.select_action(_bad(make_obs(1), state=state))
    assert _same(before, _state_of(runner))


def test_an_audio_block_of_more_than_a_minute_is_refused(make_policy, make_obs):
    runner = PolicyRunner(make_policy())
    block = np.zeros((2, 48000 * 61), np.float32)
    with pytest.raises(ObservationError, match=r"audio block of 61.0 s .*more than 60 s"):
        runner.select_action(_bad(make_obs(0), audio=block))
    assert runner.steps == 0


@pytest.mark.parametrize("kwargs, match", [({"seed": -1}, "seed must be"), ({"seed": "x"}, "seed must be"),
                                           ({"seed": 1.5}, "seed must be"), ({"device": "quantum"}, "quantum"),
                                           ({"device": "cuda:5"}, "cuda")])
def test_runner_settings_are_checked_before_anything_moves(make_policy, kwargs, match):
    from soundact import SoundactError

    with pytest.raises(SoundactError, match=match):
        PolicyRunner(make_policy(), **kwargs)


def test_a_closed_async_runner_refuses_every_step_and_reset(make_policy, make_obs):
    from soundact.runtime.errors import RunnerClosedError

    runner = AsyncPolicyRunner(make_policy(), threshold=0)
    runner.select_action(make_obs(0))  # a chunk is queued: close() must not let its actions out
    assert runner._actions
    runner.close()
    runner.close()  # closing twice is fine
    for use in (lambda: runner.select_action(make_obs(1)), runner.reset):
        with pytest.raises(RunnerClosedError, match="was closed"):
            use()


@pytest.mark.parametrize("steps", ["4", True, 2.0, None])
def test_inference_steps_must_be_an_int(make_policy, steps):
    from soundact.errors import PolicyConfigError

    with pytest.raises(PolicyConfigError, match=r"inference steps must be an int"):
        make_policy().set_inference_steps(steps)


def test_predict_action_chunk_refuses_arrays_and_mismatched_batches(make_policy):
    policy = make_policy()
    o = policy.spec.observation
    batch = {"image": torch.zeros(1, o.n_obs_steps, 3, o.image_size, o.image_size),
             "state": torch.zeros(1, o.n_obs_steps, o.state_dim),
             "audio": torch.zeros(1, o.audio_channels, o.audio_samples)}
    with pytest.raises(ObservationError, match=r"observation 'state': expected a torch.Tensor, got ndarray"):
        policy.predict_action_chunk({**batch, "state": batch["state"].numpy()})
    with pytest.raises(ObservationError, match=r"batch of 2, but 'state' has a batch of 1"):
        policy.predict_action_chunk({**batch, "image": batch["image"].repeat(2, 1, 1, 1, 1)})
    assert policy.predict_action_chunk(batch).shape == (1, policy.spec.action.horizon, policy.spec.action.dim)


def test_a_numpy_int_is_an_int_for_inference_steps(make_policy):
    policy = make_policy()
    policy.set_inference_steps(np.int64(4))
    assert policy.head.params.num_inference_steps == 4 and type(policy.head.params.num_inference_steps) is int
