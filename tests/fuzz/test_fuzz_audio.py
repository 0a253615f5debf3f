"""Fuzzed audio: blocks with NaN/Inf, the wrong channel count, rate, shape or dtype, and bad buffer settings,
through StereoRingBuffer and PolicyRunner.select_action. Each case must be an AudioInputError or ObservationError
(SoundactErrors) and must leave the buffer and the runner exactly as they were."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from fuzz.fuzz_common import fuzz, refused
from helpers import tiny_spec
from soundact import SoundactError
from soundact.runtime.audio_buffer import StereoRingBuffer
from soundact.runtime.errors import AudioInputError

RATE = 48000
CHANNELS = 2


def _good_block(n: int = 480) -> np.ndarray:
    return (0.1 * np.sin(np.arange(CHANNELS * n, dtype=np.float32) / 7.0)).reshape(CHANNELS, n)


def _with(value: float):
    def put(block_and_pos):
        block, pos = block_and_pos
        block = block.copy()
        block.reshape(-1)[pos % block.size] = value
        return block
    return put


good_blocks = st.integers(1, 2000).map(_good_block)
bad_blocks = st.one_of(
    # NaN / Inf anywhere in an otherwise good block
    st.tuples(good_blocks, st.integers(0, 10**6), st.sampled_from([float("nan"), float("inf"), float("-inf")])).map(
        lambda t: _with(t[2])((t[0], t[1]))),
    # the wrong channel count, or [samples, channels]
    st.tuples(st.integers(0, 8).filter(lambda c: c != CHANNELS), st.integers(1, 500)).map(
        lambda cn: np.zeros(cn, dtype=np.float32)),
    good_blocks.map(lambda b: b.T.copy()),
    # the wrong number of dimensions, or empty
    st.sampled_from([np.zeros(100, np.float32), np.zeros((2, 2, 50), np.float32), np.float32(0.1),
                     np.zeros((2, 0), np.float32), np.zeros((0, 0), np.float32)]),
    # dtypes that are not audio: complex, bool, strings, objects, unscaled integer types
    hnp.arrays(st.sampled_from([np.complex64, np.complex128, np.bool_, np.uint16, np.uint32, np.int64, np.uint64]),
               (CHANNELS, 64)),
    st.sampled_from([np.array([["a", "b"], ["c", "d"]]), np.array([[None, 1], [2, 3]], dtype=object),
                     "loud noise", [[0.1, 0.2], [0.3]], {"left": [0.1]}, None]),
    # floats far beyond full scale: not normalised audio
    st.tuples(good_blocks, st.integers(0, 10**6), st.floats(1.6, 1e30)).map(lambda t: _with(t[2])((t[0], t[1]))),
)
# a rate other than the buffer's (a valid rate, but not this stream's) or not a rate at all
bad_rates = st.one_of(st.integers(-10**6, 10**6).filter(lambda r: r != RATE),
                      st.floats(allow_nan=True).filter(lambda r: r != RATE),
                      st.sampled_from([True, "48000", [RATE], 48000.5]))
NOT_RATES = [0, -1, 2.5, float("nan"), float("inf"), True, None, "48000", 10**12]


@given(st.one_of(st.tuples(bad_blocks, st.just(RATE)), st.tuples(good_blocks, bad_rates | st.just(None))))
@fuzz(90)
def test_a_bad_block_is_refused_and_changes_nothing(case):
    block, rate = case
    buf = StereoRingBuffer(CHANNELS, RATE, 0.5, 16000)
    buf.push(_good_block(3000), RATE)
    before = buf.snapshot()
    refused(lambda: buf.push(block, rate), f"push of {type(block).__name__} at {rate!r}", AudioInputError)
    assert np.array_equal(buf.snapshot(), before)
    buf.push(_good_block(10), RATE)  # and the buffer still works
    assert buf.window().shape == (CHANNELS, 8000)


bad_settings = st.one_of(
    st.tuples(st.sampled_from([0, -1, 2.5, True, "2", None, 10**20]), st.just(RATE), st.just(0.5), st.just(16000)),
    st.tuples(st.just(2), st.sampled_from(NOT_RATES), st.just(0.5), st.just(16000)),
    st.tuples(st.just(2), st.just(RATE), st.sampled_from([0, -1.0, float("nan"), float("inf"), "1", None, 1e-9, 1e9]),
              st.just(16000)),
    st.tuples(st.just(2), st.just(RATE), st.just(0.5), st.sampled_from(NOT_RATES)),
)


@given(bad_settings)
@fuzz(30)
def test_a_buffer_with_bad_settings_is_refused(args):
    refused(lambda: StereoRingBuffer(*args), f"StereoRingBuffer{args!r:.80}", AudioInputError)


@pytest.fixture(scope="module")
def runner():
    from soundact.policy import SoundActPolicy
    from soundact.runtime.runner import PolicyRunner

    spec = tiny_spec("audio_only")
    policy = SoundActPolicy(spec)
    rng = np.random.default_rng(0)
    policy.normalizer.fit({"state": rng.standard_normal((50, spec.observation.state_dim)),
                           "action": rng.standard_normal((50, spec.action.dim))})
    r = PolicyRunner(policy, audio_rate=RATE)
    r.select_action({"state": np.zeros(spec.observation.state_dim, np.float32), "audio": _good_block(2400)})
    return r


bad_states = st.sampled_from([np.zeros(3), np.zeros(5), np.zeros((2, 4)), np.full(4, np.nan), np.array([1, 2, np.inf, 0]),
                              "abc", None, [[1, 2], [3]], np.array(["a"] * 4), {"x": 1}])
bad_observations = st.one_of(
    bad_blocks.map(lambda b: {"state": np.zeros(4, np.float32), "audio": b}),
    bad_states.map(lambda s: {"state": s, "audio": _good_block()}),
    st.sampled_from([{}, {"state": np.zeros(4, np.float32)}, {"audio": _good_block()}, None, [1, 2], "obs",
                     {"state": np.zeros(4, np.float32), "audio": None}]),
)


@given(st.one_of(st.tuples(bad_observations, st.just(None)),
                 st.tuples(st.just({"state": np.zeros(4, np.float32), "audio": _good_block()}), bad_rates)))
@fuzz(50)
def test_select_action_refuses_a_bad_observation_and_changes_nothing(runner, case):
    obs, rate = case
    steps, chunks, audio = runner.steps, runner.chunks_predicted, runner.audio.snapshot()
    queued = len(runner._actions)
    refused(lambda: runner.select_action(obs, audio_rate=rate), f"select_action({obs!r:.80}, {rate!r})", SoundactError)
    assert (runner.steps, runner.chunks_predicted, len(runner._actions)) == (steps, chunks, queued)
    assert np.array_equal(runner.audio.snapshot(), audio)
