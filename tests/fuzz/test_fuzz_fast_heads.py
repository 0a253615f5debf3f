"""The surfaces of the few-step heads, real-time chunking and distillation, generated: a flow head's params in a spec,
a committed prefix of any shape or value and its soft weights, an async runner's delay, chunking settings and mask,
an oracle memory's ground truth, a step count through
``soundact eval --inference-steps`` and ``soundact distill``, a memory's params. Each bad case ends in a
``SoundactError`` naming what was wrong (through the CLI: exit 2, one ``error:`` line, no traceback); each good
one works."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from fuzz.fuzz_common import assert_cli_refused, fuzz, refused, snapshot
from helpers import synthetic_store, tiny_spec
from soundact.policy import SoundActPolicy
from soundact.runtime import AsyncPolicyRunner
from soundact.specs import SpecError, load_spec

ANY_VALUE = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                      st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
                      st.lists(st.integers(-5, 300), max_size=4))
FLOW_FIELDS = ["num_inference_steps", "solver", "time_sampling", "u_shape", "clip_sample", "down_dims",
               "kernel_size", "n_groups", "step_embed_dim", "scheduler", "steps"]
MEMORY_FIELDS = ["history_steps", "frame_s", "band_hz", "max_lag_s", "threshold_db", "half_life_s", "horizon_s",
                 "token_dropout"]


@fuzz(120)
@given(st.dictionaries(st.sampled_from(FLOW_FIELDS), ANY_VALUE, min_size=1, max_size=3))
def test_a_flow_head_s_params_are_validated_with_the_spec(params):
    overlay = {"head": {"params": params}}
    try:
        spec = load_spec(tiny_spec("ours_flow").model_dump(), overlay)
    except SpecError as exc:
        assert "head.params" in str(exc), exc  # the error names the field's place
        return
    except Exception as exc:  # noqa: BLE001 - anything but a SpecError fails the case
        raise AssertionError(f"{params}: {type(exc).__name__}: {exc}") from exc
    p = spec.head.params
    assert 1 <= p["num_inference_steps"] <= 100 and p["solver"] in ("euler", "midpoint")


@fuzz(60)
@given(st.dictionaries(st.sampled_from(MEMORY_FIELDS), ANY_VALUE, min_size=1, max_size=3))
def test_a_memory_s_params_are_validated_with_the_spec(params):
    from helpers import SPECS, TINY

    try:
        load_spec(SPECS / "memory" / "ours+bearing_latch.yaml", "cpu", TINY, {"memory": {"params": params}})
    except SpecError as exc:
        assert "memory" in str(exc), exc
    except Exception as exc:  # noqa: BLE001
        raise AssertionError(f"{params}: {type(exc).__name__}: {exc}") from exc


@pytest.fixture(scope="module")
def flow_policy():
    torch.manual_seed(0)
    policy = SoundActPolicy(tiny_spec("ours_flow"))
    policy.normalizer.fit({"state": torch.randn(16, 4), "action": 0.01 * torch.randn(16, 3)})
    return policy.eval()


def _obs(policy, batch=1):
    o = policy.spec.observation
    return {"image": torch.rand(batch, o.n_obs_steps, 3, o.image_size, o.image_size),
            "state": torch.zeros(batch, o.n_obs_steps, o.state_dim),
            "audio": torch.zeros(batch, o.audio_channels, o.audio_samples)}


@fuzz(80)
@given(batch=st.integers(0, 3), d=st.integers(-1, 20), dim=st.integers(0, 5), ndim=st.integers(1, 4),
       value=st.sampled_from([0.0, 0.01, math.nan, math.inf, -math.inf, 1e30]))
def test_a_committed_prefix_of_any_shape_or_value(flow_policy, batch, d, dim, ndim, value):
    a = flow_policy.spec.action
    shape = [batch, max(d, 0), dim, 1][:ndim]
    prefix = torch.full(shape, value) if all(s >= 0 for s in shape) else torch.zeros(0)
    good = (ndim == 3 and batch == 1 and dim == a.dim and 0 <= d < a.horizon and math.isfinite(value) and value < 1e6)
    if good:
        with torch.no_grad():
            out = flow_policy.predict_action_chunk(_obs(flow_policy), prefix=prefix)
        torch.testing.assert_close(out[:, :d], prefix, atol=1e-5, rtol=1e-4)
    elif ndim == 3 and batch == 1 and dim == a.dim and 0 <= d < a.horizon and math.isfinite(value):
        pass  # finite but huge: the normaliser's arithmetic, not a shape or value the policy can refuse by rule
    else:
        err = refused(lambda: flow_policy.predict_action_chunk(_obs(flow_policy), prefix=prefix), f"prefix {shape}")
        assert "prefix" in str(err)


@fuzz(80)
@given(delay=st.one_of(st.integers(-3, 20), st.floats(allow_nan=True), st.booleans(), st.none()),
       threshold=st.one_of(st.none(), st.integers(-2, 9)), rtc=st.sampled_from([None, True, False]))
def test_an_async_runner_s_delay_and_chunking_settings(flow_policy, delay, threshold, rtc):
    horizon, n = flow_policy.spec.action.horizon, flow_policy.spec.action.n_action_steps
    ok_delay = delay is None or (type(delay) is int and 0 <= delay <= horizon)
    ok_threshold = threshold is None or 0 <= threshold <= n - 1
    if ok_delay and ok_threshold:
        runner = AsyncPolicyRunner(flow_policy, delay_steps=delay, threshold=threshold, real_time_chunking=rtc)
        assert runner.real_time_chunking == (rtc is not False)  # a flow head can
        runner.close()
    else:
        err = refused(lambda: AsyncPolicyRunner(flow_policy, delay_steps=delay, threshold=threshold,
                                                real_time_chunking=rtc), f"delay {delay!r} threshold {threshold!r}")
        assert ("delay_steps" in str(err)) or ("threshold" in str(err))


WEIGHT_VALUES = st.sampled_from([0.0, 0.3, 1.0, -0.01, 1.01, math.nan, math.inf, -math.inf])


@fuzz(60)
@given(d=st.integers(1, 6), length=st.integers(0, 8), values=st.lists(WEIGHT_VALUES, min_size=8, max_size=8))
def test_soft_prefix_weights_of_any_length_or_value(flow_policy, d, length, values):
    prefix = torch.full((1, d, flow_policy.spec.action.dim), 0.01)
    weight = torch.tensor(values[:length])
    good = length == d and all(math.isfinite(v) and 0 <= v <= 1 for v in values[:length])
    if good:
        with torch.no_grad():
            out = flow_policy.predict_action_chunk(_obs(flow_policy), prefix=prefix, prefix_weight=weight)
        kept = weight == 1
        torch.testing.assert_close(out[:, :d][:, kept], prefix[:, kept], atol=1e-5, rtol=1e-4)
        assert torch.isfinite(out).all()
    else:
        err = refused(lambda: flow_policy.predict_action_chunk(_obs(flow_policy), prefix=prefix, prefix_weight=weight),
                      f"prefix_weight {values[:length]} for d={d}")
        assert "prefix_weight" in str(err)


@fuzz(30)
@given(mask=st.one_of(st.sampled_from(["hard", "soft"]), ANY_VALUE))
def test_an_async_runner_s_rtc_mask(flow_policy, mask):
    if mask in ("hard", "soft"):
        runner = AsyncPolicyRunner(flow_policy, rtc_mask=mask)
        assert runner.rtc_mask == mask
        runner.close()
    else:
        err = refused(lambda: AsyncPolicyRunner(flow_policy, rtc_mask=mask), f"rtc_mask {mask!r}")
        assert "rtc_mask" in str(err)


@pytest.fixture(scope="module")
def oracle_policy():
    torch.manual_seed(0)
    spec = load_spec(tiny_spec("ours").model_dump(), {"memory": {"name": "oracle_latch", "params": {}}})
    policy = SoundActPolicy(spec)
    policy.normalizer.fit({"state": torch.randn(16, 4), "action": 0.01 * torch.randn(16, 3)})
    return policy.eval()


@fuzz(50)
@given(value=st.one_of(ANY_VALUE, st.tuples(st.floats(allow_nan=True, allow_infinity=True),
                                            st.floats(allow_nan=True, allow_infinity=True))),
       key=st.sampled_from(["clock_xy", "clock", ""]))
def test_an_oracle_runner_s_ground_truth(oracle_policy, value, key):
    from soundact.runtime import PolicyRunner

    runner = PolicyRunner(oracle_policy, audio_rate=48000)
    try:
        xy = [] if isinstance(value, str) else [float(v) for v in value]  # type: ignore[union-attr]
    except (TypeError, ValueError):
        xy = []
    if key == "clock_xy" and len(xy) == 2 and all(math.isfinite(v) for v in xy):
        runner.reset(privileged={key: value})
        assert runner.privileged == {"clock_xy": value}
    else:
        err = refused(lambda: runner.reset(privileged={key: value}), f"privileged {key}={value!r}")
        assert "clock_xy" in str(err)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    from soundact.train.trainer import train

    root = tmp_path_factory.mktemp("fast-heads")
    data = root / "d.zarr"
    synthetic_store(data)
    train(tiny_spec("ours"), data, root / "diffusion", max_steps=2, progress=False)
    return root


def _refused_anywhere(argv, capsys, command) -> str:
    """Refused by argparse (a flag that is not a positive integer: SystemExit 2 and its usage line) or by the
    command (exit 2): either way one ``soundact COMMAND: error:`` line and no traceback."""
    try:
        return assert_cli_refused(argv, capsys, command)
    except SystemExit as exc:
        err = capsys.readouterr().err
        assert exc.code == 2 and f"soundact {command}: error: " in err and "Traceback" not in err, err
        return err


STEP_TEXT = st.one_of(st.integers(-5, 200).map(str), st.sampled_from(["", "two", "1.5", "nan", "1e3", "0x2", "-0"]))


@fuzz(40)
@given(steps=STEP_TEXT)
def test_eval_inference_steps_from_the_command_line(runs, capsys, steps):
    argv = ["eval", str(runs / "diffusion"), "--inference-steps", steps, "--episodes", "1", "--no-progress"]
    if steps.isdigit() and 1 <= int(steps) <= 50:  # the tiny policy's 50 training timesteps: a valid count
        return  # (an evaluation: tests/cli/test_cli.py runs those)
    err = _refused_anywhere(argv, capsys, "eval")
    assert "--inference-steps" in err


@fuzz(40)
@given(steps=STEP_TEXT, teacher_steps=st.one_of(st.none(), STEP_TEXT))
def test_distill_step_counts_from_the_command_line(runs, capsys, steps, teacher_steps):
    out = runs / "student-never"
    argv = ["distill", str(runs / "diffusion"), "--steps", steps, "--out", str(out), "--max-steps", "1",
            "--no-progress"] + ([] if teacher_steps is None else ["--teacher-steps", teacher_steps])
    good_steps = steps.isdigit() and 1 <= int(steps) <= 100
    good_teacher = teacher_steps is None or (teacher_steps.isdigit() and 1 <= int(teacher_steps) <= 50)
    if good_steps and good_teacher:
        return  # a valid distillation: tests/train/test_distill.py runs those
    before = snapshot(runs / "diffusion")
    err = _refused_anywhere(argv, capsys, "distill")
    assert "steps" in err
    assert snapshot(runs / "diffusion") == before and not out.exists()  # nothing written, the teacher untouched

