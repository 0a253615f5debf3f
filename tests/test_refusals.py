"""Deliberate errors that used to surface as a bare traceback or a builtin exception: each is now a SoundactError
naming what was wrong (a NaN weight in a training state, a batch larger than the data, a damaged chunk shape, a
column of strings, a device this machine lacks, an unknown head-weights kind, a diverged loss)."""

from __future__ import annotations

import json

import pytest
import torch

from helpers import synthetic_store, tiny_spec
from soundact import SoundactError
from soundact.checkpoint import CheckpointError, load_policy, load_train_state, save_policy, save_train_state
from soundact.cli import main
from soundact.errors import TrainingError
from soundact.specs import dump_spec


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "episodes.zarr"
    synthetic_store(path)
    return path


@pytest.mark.parametrize("where", ["model", "ema"])
def test_a_nan_weight_in_a_training_state_is_refused_on_load(tmp_path, where):
    state = {"spec": dump_spec(tiny_spec("audio_only")), "step": 3, "model": {"w": torch.ones(4)},
             "ema": {"shadow_params": [torch.ones(4)]}}
    (state["model"]["w"] if where == "model" else state["ema"]["shadow_params"][0])[2] = float("nan")
    save_train_state(tmp_path / "train_state.pt", state)
    with pytest.raises(CheckpointError, match=r"non-finite values .*1 NaN"):
        load_train_state(tmp_path / "train_state.pt")


def test_a_resume_from_a_nan_training_state_is_a_clear_error_before_any_step(dataset, tmp_path, capsys):
    from soundact.train.trainer import train

    run = tmp_path / "run"
    train(tiny_spec("audio_only"), dataset, run, max_steps=1, progress=False)
    state = load_train_state(run / "train_state.pt")
    first = next(k for k, v in state["model"].items() if v.is_floating_point())
    state["model"][first].view(-1)[0] = float("nan")
    torch.save(state, run / "train_state.pt")
    code = main(["train", str(_spec_file(tmp_path)), "--data", str(dataset), "--out", str(run), "--max-steps", "1",
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "non-finite values" in err and "Traceback" not in err


def _spec_file(tmp_path):
    path = tmp_path / "audio_only.yaml"
    path.write_text(dump_spec(tiny_spec("audio_only")))
    return path


def test_a_batch_larger_than_the_dataset_is_refused(dataset, tmp_path):
    from soundact.train.trainer import train

    with pytest.raises(TrainingError, match=r"batch_size 64 is larger than the 36 training windows"):
        train(tiny_spec("audio_only", batch_size=64), dataset, tmp_path / "run", max_steps=1, progress=False)
    assert not (tmp_path / "run").exists()


def test_a_diverged_loss_is_a_training_error_and_still_a_floating_point_error():
    from soundact.train.trainer import DivergedError

    assert issubclass(DivergedError, TrainingError) and issubclass(DivergedError, FloatingPointError)


def test_a_chunk_shape_with_an_empty_axis_is_a_dataset_error(dataset, tmp_path):
    import shutil

    copy = tmp_path / "ds.zarr"
    shutil.copytree(dataset, copy)
    cfg = copy / "data" / "state" / "zarr.json"
    doc = json.loads(cfg.read_text())
    doc["chunk_grid"]["configuration"]["chunk_shape"][0] = 0
    cfg.write_text(json.dumps(doc))
    with pytest.raises(SoundactError):  # zarr itself, or the store's own check: never a bare traceback
        from soundact.data.store import EpisodeStore

        EpisodeStore.open(copy).verify()


def test_a_lerobot_state_column_of_strings_is_a_bridge_error(tmp_path):
    pytest.importorskip("pyarrow")
    import pyarrow as pa
    import pyarrow.parquet as pq

    from soundact.data.bridges import BridgeError
    from soundact.data.bridges.lerobot import export_lerobot, import_lerobot

    store = synthetic_store(tmp_path / "s.zarr", episodes=1, steps=4)
    lr = export_lerobot(store, tmp_path / "lr", video=False)
    data = next((lr / "data").rglob("*.parquet"))
    table = pq.read_table(data)
    strings = pa.array([["a", "b", "c", "d"]] * table.num_rows, type=pa.list_(pa.string(), 4))
    table = table.set_column(table.schema.get_field_index("observation.state"), "observation.state", strings)
    pq.write_table(table, data)
    with pytest.raises(BridgeError, match=r"column 'observation.state' holds fixed_size_list<.*string>.* values, expected numbers"):
        import_lerobot(lr, tmp_path / "back.zarr")
    assert not (tmp_path / "back.zarr").exists()


def test_a_device_this_machine_lacks_is_refused_by_load_policy_and_the_cli(tmp_path, capsys, monkeypatch):
    from soundact.devices import DeviceError
    from soundact.policy import SoundActPolicy

    path = save_policy(tmp_path / "model.safetensors", SoundActPolicy(tiny_spec("audio_only")))
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(DeviceError, match="sees no CUDA device"):
        load_policy(path, device="cuda")
    with pytest.raises(DeviceError, match="not a device name"):
        load_policy(path, device="gpu0")
    assert main(["eval", str(path), "--device", "cuda", "--episodes", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "sees no CUDA device" in err and "Traceback" not in err


def test_an_unknown_head_weights_kind_is_a_soundact_error():
    from soundact.policy import PolicyConfigError, SoundActPolicy

    with pytest.raises(PolicyConfigError, match="head weights must be auto, fp32 or int8, got 'int4'"):
        SoundActPolicy(tiny_spec("ours")).set_head_weights("int4")
