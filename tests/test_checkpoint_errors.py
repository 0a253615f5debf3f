"""Bogus checkpoints: each way a model file or a training state can be broken is a CheckpointError naming it."""

from __future__ import annotations

import json

import pytest
import torch
from safetensors.torch import load_file, save_file

from helpers import tiny_spec
from soundact import SoundactError
from soundact.checkpoint import FORMAT, CheckpointError, load_policy, load_train_state, read_policy_file, save_policy
from soundact.specs import dump_spec


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A valid checkpoint of a tiny randomly initialised policy: (path, tensors, metadata)."""
    from safetensors import safe_open

    from soundact.policy import SoundActPolicy

    path = save_policy(tmp_path_factory.mktemp("ckpt") / "model.safetensors", SoundActPolicy(tiny_spec("audio_only")))
    with safe_open(str(path), framework="pt") as fh:
        meta = fh.metadata()
    return path, load_file(str(path)), meta


def rewrite(tmp_path, good, *, tensors=None, meta=None):
    path = tmp_path / "bogus.safetensors"
    save_file(tensors if tensors is not None else good[1], str(path), metadata=meta if meta is not None else good[2])
    return path


def test_the_good_checkpoint_loads(good):
    spec, tensors, extra = read_policy_file(good[0])
    assert spec.name.startswith("audio_only") and tensors and extra == {}


@pytest.mark.parametrize("value, what", [(float("nan"), "1 NaN, 0 Inf"), (float("inf"), "0 NaN, 1 Inf")])
def test_non_finite_weights_are_refused(good, tmp_path, value, what):
    tensors = {k: v.clone() for k, v in good[1].items()}
    name = next(k for k, v in tensors.items() if v.is_floating_point() and v.numel() > 1)
    tensors[name].view(-1)[0] = value
    path = rewrite(tmp_path, good, tensors=tensors)
    with pytest.raises(CheckpointError) as err:
        load_policy(path)
    msg = str(err.value)
    assert str(path) in msg and name in msg and what in msg and "non-finite" in msg


@pytest.mark.parametrize("edit, problem", [
    (lambda t: t.update({"normalizer.action_max": t["normalizer.action_max"] + 1.2e28}), r"reaches 1\.2e\+28, beyond"),
    (lambda t: t.update({"normalizer.state_min": torch.full_like(t["normalizer.state_min"], -3e38)}), r"'state'"),
    (lambda t: t.update({"normalizer.action_min": t["normalizer.action_max"] + 1.0}), r"inverted in dimension 0"),
])
def test_a_normaliser_range_no_dataset_could_give_is_refused(good, tmp_path, edit, problem):
    tensors = dict(good[1])
    edit(tensors)
    with pytest.raises(CheckpointError, match=problem):
        load_policy(rewrite(tmp_path, good, tensors=tensors))


def test_an_embedded_spec_that_is_not_yaml_is_refused(good, tmp_path):
    path = rewrite(tmp_path, good, meta={**good[2], "spec": "name: [unclosed\nwidth: 8\n"})
    with pytest.raises(CheckpointError, match=r"embedded spec is not valid YAML at line \d+, column \d+") as err:
        read_policy_file(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("text, problem", [
    ("- just\n- a list\n", "expected a mapping at the top level, got list"),
    ("name: x\nwidth: -3\nfusion: {name: concat}\nhead: {name: mlp}\naudio_encoder: {name: mono}\n", "width"),
    ("name: x\nfusion: {name: concat}\nhead: {name: no_such_head}\naudio_encoder: {name: mono}\n", "head.name"),
])
def test_an_embedded_spec_that_is_not_a_valid_spec_is_refused(good, tmp_path, text, problem):
    path = rewrite(tmp_path, good, meta={**good[2], "spec": text})
    with pytest.raises(CheckpointError, match="embedded spec is not a valid spec") as err:
        read_policy_file(path)
    assert str(path) in str(err.value) and problem in str(err.value)


def test_a_file_without_an_embedded_spec_is_refused(good, tmp_path):
    path = rewrite(tmp_path, good, meta={"format": FORMAT})
    with pytest.raises(CheckpointError, match="not a soundact policy"):
        read_policy_file(path)


def test_broken_extra_metadata_is_refused(good, tmp_path):
    path = rewrite(tmp_path, good, meta={**good[2], "extra": "{step: 3"})
    with pytest.raises(CheckpointError, match="'extra' metadata is not valid JSON"):
        read_policy_file(path)
    path = rewrite(tmp_path, good, meta={**good[2], "extra": json.dumps([1, 2])})
    with pytest.raises(CheckpointError, match="must be a JSON object, got list"):
        read_policy_file(path)


@pytest.mark.parametrize("keep", [0, 5, 8, 200, 0.5, -1])
def test_a_truncated_safetensors_file_is_refused(good, tmp_path, keep):
    data = good[0].read_bytes()
    n = int(len(data) * keep) if isinstance(keep, float) else (len(data) + keep if keep < 0 else keep)
    path = tmp_path / "cut.safetensors"
    path.write_bytes(data[:n])
    with pytest.raises(CheckpointError, match="not a readable safetensors file") as err:
        load_policy(path)
    assert str(path) in str(err.value)


def test_a_run_folder_without_a_model_is_refused(tmp_path):
    with pytest.raises(CheckpointError, match=r"model\.safetensors' does not exist"):
        load_policy(tmp_path)


@pytest.fixture(scope="module")
def good_state(tmp_path_factory):
    from soundact.checkpoint import save_train_state

    path = tmp_path_factory.mktemp("state") / "train_state.pt"
    save_train_state(path, {"spec": dump_spec(tiny_spec("audio_only")), "step": 3, "model": {"w": torch.ones(64, 64)}})
    return path


def test_the_good_training_state_loads(good_state):
    assert load_train_state(good_state)["step"] == 3


@pytest.mark.parametrize("fraction", [0.0, 0.1, 0.5, 0.9, 0.999])
def test_a_truncated_training_state_is_refused(good_state, tmp_path, fraction):
    data = good_state.read_bytes()
    path = tmp_path / "train_state.pt"
    path.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(CheckpointError, match="cannot be read") as err:
        load_train_state(path)
    assert str(path) in str(err.value) and "delete it" in str(err.value)


@pytest.mark.parametrize("state, problem", [
    ([1, 2, 3], "a list, not a dict"),
    ({"step": 1}, "no spec, model"),
    ({"spec": "x", "step": -2, "model": {}}, "step must be an int >= 0, got -2"),
    ({"spec": "x", "step": "7", "model": {}}, "step must be an int >= 0, got '7'"),
])
def test_a_training_state_of_the_wrong_shape_is_refused(tmp_path, state, problem):
    path = tmp_path / "train_state.pt"
    torch.save(state, path)
    with pytest.raises(CheckpointError, match="training state") as err:
        load_train_state(path)
    assert problem in str(err.value)


def test_a_pickled_object_is_refused_not_run(tmp_path):
    path = tmp_path / "train_state.pt"
    torch.save({"spec": "x", "step": 1, "model": {}, "obj": SoundactError("x")}, path)  # not a tensor or plain data
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_train_state(path)


def test_checkpoint_errors_are_soundact_errors_and_value_errors():
    assert issubclass(CheckpointError, SoundactError) and issubclass(CheckpointError, ValueError)
