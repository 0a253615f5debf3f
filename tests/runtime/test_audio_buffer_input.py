"""The streaming audio buffer's input checks and integer PCM scaling."""

from __future__ import annotations

import numpy as np
import pytest

from soundact.policy import ObservationError
from soundact.runtime.audio_buffer import StereoRingBuffer
from soundact.runtime.errors import AudioInputError


def _buf(rate=100, seconds=1.0):
    return StereoRingBuffer(channels=2, input_rate=rate, seconds=seconds, output_rate=rate)


@pytest.mark.parametrize("kwargs, message", [
    ({"channels": 0}, "channels must be a positive int, got 0"),
    ({"channels": True}, "channels must be a positive int, got True"),
    ({"channels": 2.0}, "channels must be a positive int, got 2.0"),
    ({"seconds": 0}, "seconds must be a positive finite number, got 0"),
    ({"seconds": float("nan")}, "seconds must be a positive finite number, got nan"),
    ({"seconds": float("inf")}, "seconds must be a positive finite number, got inf"),
    ({"seconds": "2"}, "seconds must be a positive number, got '2'"),
    ({"seconds": 1e-6}, "holds no sample"),
    ({"input_rate": 0}, "input rate must be a positive finite number, got 0"),
    ({"input_rate": -48000}, "input rate must be a positive finite number, got -48000"),
    ({"input_rate": 44100.5}, "input rate must be a whole number of Hz"),
    ({"output_rate": 0}, "output rate .*must be a positive finite number, got 0"),
])
def test_bad_buffer_setup_is_refused(kwargs, message):
    args = dict(channels=2, input_rate=48000, seconds=1.0, output_rate=16000) | kwargs
    with pytest.raises(AudioInputError, match=message):
        StereoRingBuffer(**args)


@pytest.mark.parametrize("block, message", [
    (np.zeros((2, 0), np.float32), "audio block is empty"),
    (np.array([["a", "b"], ["c", "d"]]), "must be numeric .* got dtype <U1"),
    (np.array([[object(), 1]], dtype=object).repeat(2, 0), "must be numeric .* got dtype object"),
    ([[0.1, 0.2], [0.3]], "not an array of samples"),
    (np.zeros((2, 4), np.complex64), "complex"),
    (np.ones((2, 4), bool), "must be numeric .* got dtype bool"),
    (np.full((2, 4), np.inf, np.float32), "NaN or Inf"),
    (np.array([[0.0, np.nan], [0.0, 0.0]], np.float64), "NaN or Inf values \\(1 samples\\)"),
    (np.zeros((3, 4), np.float32), "expected \\[channels=2, samples\\], got \\[3, 4\\]"),
    (np.zeros(4, np.float32), "expected \\[channels=2, samples\\], got \\[4\\]"),
    (np.zeros((4, 2), np.float32), "looks like \\[samples, channels\\]: transpose it"),
    (np.full((2, 4), 16000.0, np.float32), "not normalised audio: peak \\|x\\| = 1.6e\\+04 > 1.5"),
    (np.full((2, 4), -1.6, np.float32), "not normalised audio"),
    (np.zeros((2, 4), np.int64), "integer PCM must be int8, uint8, int16 or int32"),
    (np.zeros((2, 4), np.uint16), "integer PCM must be int8, uint8, int16 or int32"),
])
def test_bad_blocks_are_refused_with_what_was_wrong(block, message):
    buf = _buf()
    buf.push(np.full((2, 10), 0.5, np.float32), 100)
    before = buf.window().numpy().copy()
    with pytest.raises(AudioInputError, match=message):
        buf.push(block, 100)
    assert np.array_equal(buf.window().numpy(), before)  # a refused block changes nothing


@pytest.mark.parametrize("rate, message", [
    (0, "sample rate must be a positive finite number, got 0"),
    (-100, "sample rate must be a positive finite number"),
    (float("nan"), "sample rate must be a positive finite number"),
    (None, "sample rate must be a positive number, got None"),
    (200, "at 200 Hz, but this buffer was set up for 100 Hz"),
])
def test_bad_block_rates_are_refused(rate, message):
    with pytest.raises(AudioInputError, match=message):
        _buf().push(np.zeros((2, 4), np.float32), rate)


def test_audio_errors_are_observation_errors_and_value_errors():
    assert issubclass(AudioInputError, ObservationError) and issubclass(AudioInputError, ValueError)


@pytest.mark.parametrize("dtype, full_scale, offset", [
    (np.int16, 32768, 0), (np.int32, 2**31, 0), (np.int8, 128, 0), (np.uint8, 128, 128),
])
def test_integer_pcm_is_scaled_to_unit_range(dtype, full_scale, offset):
    info = np.iinfo(dtype)
    values = np.array([info.min, -full_scale // 2 + offset, offset, full_scale // 4 + offset, info.max], dtype=dtype)
    buf = _buf(seconds=0.05)  # 5 samples
    buf.push(np.stack([values, values]), 100)
    w = buf.window().numpy()
    expected = (values.astype(np.float64) - offset) / full_scale
    assert np.allclose(w[0], expected, atol=1e-7)
    assert w[0, 0] == -1.0 and w[0, 2] == 0.0 and 0.99 <= w[0, -1] <= 1.0  # full scale, not 127 or 32767


def test_int16_pcm_of_a_tone_matches_the_float_tone():
    t = np.arange(100) / 100
    tone = 0.5 * np.sin(2 * np.pi * 5 * t)
    as_float, as_pcm = _buf(), _buf()
    as_float.push(np.stack([tone, tone]).astype(np.float32), 100)
    as_pcm.push(np.round(np.stack([tone, tone]) * 32768).astype(np.int16), 100)
    assert np.abs(as_float.window().numpy() - as_pcm.window().numpy()).max() < 1 / 32768


def test_float64_and_headroom_up_to_1_5_are_taken():
    buf = _buf(seconds=0.04)
    block = np.array([[1.4, -1.5, 0.25, 0.0]] * 2, dtype=np.float64)
    buf.push(block, 100)
    assert buf.window().dtype.is_floating_point
    assert np.allclose(buf.window().numpy(), block.astype(np.float32))


def test_runtime_errors_share_the_library_root():
    from soundact.errors import SoundactError
    from soundact.runtime.errors import UnsafeActionError

    for cls in (AudioInputError, ObservationError, UnsafeActionError):
        assert issubclass(cls, SoundactError) and issubclass(cls, ValueError)


def test_frames_ending_at_reads_the_samples_before_each_end_until_they_leave_the_buffer():
    """A ramp whose values are the sample indices: each frame must be exactly the samples before its end, for
    every end still in the buffer, and an end whose frame has left the buffer is refused (not read as zeros)."""
    buf = StereoRingBuffer(2, 1000, 1.0, 1000)  # no resampling: the values come back as they went in
    ramp = np.tile(np.arange(2500, dtype=np.float32) / 2500, (2, 1))
    ends = []
    for k in range(25):
        buf.append(ramp[:, k * 100:(k + 1) * 100])
        ends.append(buf.written)
    frame = 64
    oldest = buf.written - (buf.capacity - buf.tail_input_samples(frame))  # the last end still readable
    assert buf.readable(oldest, frame) and not buf.readable(oldest - 1, frame)
    readable = [e for e in ends if buf.readable(e, frame)]
    assert readable == [e for e in ends if e >= oldest] and len(readable) < len(ends)
    got = buf.frames_ending_at(readable + [oldest], frame).numpy()
    for row, end in zip(got, readable + [oldest]):
        np.testing.assert_array_equal(row, ramp[:, end - frame:end])
    with pytest.raises(AudioInputError, match="no longer in the 1.0 s buffer"):
        buf.frames_ending_at([oldest - 1], frame)
    assert buf.frames_ending_at([], frame).shape == (0, 2, frame)
    buf.reset()
    assert buf.written == 0
