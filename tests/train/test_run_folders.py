"""Run folders: a spec name cannot escape the output folder, a trained model is never silently replaced, a bad
step budget is refused, the log has its header from the start, and a resume with another spec is a clear error."""

from __future__ import annotations

import csv
import os
import subprocess
import sys

import pytest

from helpers import ROOT, synthetic_store, tiny_spec
from soundact import SoundactError
from soundact.cli import main
from soundact.errors import TrainingError
from soundact.specs import SpecError, dump_spec, read_yaml, resolve_spec
from soundact.train.trainer import train


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "episodes.zarr"
    synthetic_store(path)
    return path


def spec_file(tmp_path, name=None, **training):
    """A tiny resolved spec as a YAML file (what `soundact train` reads)."""
    text = dump_spec(tiny_spec("audio_only", **training))
    if name is not None:
        text = text.replace(f"name: {tiny_spec('audio_only').name}\n", f"name: {name!r}\n", 1)
        assert f"name: {name!r}" in text
    path = tmp_path / "spec.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("name", ["../../x", "a/b", "..", ".", "runs\\x", "/abs", "a b", "", "x\n"])
def test_a_spec_name_that_is_not_a_plain_folder_name_is_refused(name):
    data = read_yaml(ROOT / "specs" / "ours.yaml")
    with pytest.raises(SpecError) as err:
        resolve_spec({**data, "name": name}, "s.yaml")
    assert "  name: " in str(err.value) and "letters, digits and . _ - @ + only" in str(err.value)


@pytest.mark.parametrize("name", ["ours", "ours@cpu@tiny", "av_mono-2+mlp", "v1.2"])
def test_ordinary_spec_names_pass(name):
    data = read_yaml(ROOT / "specs" / "ours.yaml")
    assert resolve_spec({**data, "name": name}, "s.yaml").name == name


def test_train_with_an_escaping_name_writes_nothing_outside_the_output_folder(dataset, tmp_path, capsys, monkeypatch):
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    spec = spec_file(work, name="../../escaped")
    assert main(["train", str(spec), "--data", str(dataset), "--max-steps", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "soundact train: error:" in err and "name" in err and "Traceback" not in err
    assert not (tmp_path / "escaped").exists() and not (work / "runs").exists()


def test_a_trained_model_without_its_training_state_is_not_overwritten(dataset, tmp_path, capsys):
    run = tmp_path / "run"
    train(tiny_spec("audio_only"), dataset, run, max_steps=1, progress=False)
    (run / "train_state.pt").unlink()
    before = (run / "model.safetensors").read_bytes()
    with pytest.raises(TrainingError, match=r"holds a trained model \(model\.safetensors\) but no train_state\.pt") as err:
        train(tiny_spec("audio_only"), dataset, run, max_steps=2, progress=False)
    assert "--overwrite" in str(err.value) and "new --out" in str(err.value)
    assert (run / "model.safetensors").read_bytes() == before
    # through the CLI: one line, exit 2; with --overwrite a fresh run replaces it
    spec = spec_file(tmp_path)
    args = ["train", str(spec), "--data", str(dataset), "--out", str(run), "--max-steps", "2", "--no-progress"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "soundact train: error:" in err and "--overwrite" in err and "Traceback" not in err
    assert main(args + ["--overwrite"]) == 0
    assert (run / "model.safetensors").read_bytes() != before
    with open(run / "metrics.csv") as fh:
        assert [int(r["step"]) for r in csv.DictReader(fh)] == [2]  # the old run's rows are gone


def test_overwrite_replaces_a_run_of_another_spec(dataset, tmp_path):
    run = tmp_path / "run"
    train(tiny_spec("audio_only"), dataset, run, max_steps=1, progress=False)
    other = tiny_spec("audio_only", lr=5e-4)
    result = train(other, dataset, run, max_steps=1, progress=False, overwrite=True)
    assert result.steps == 1 and (run / "spec.yaml").read_text() == dump_spec(other)


@pytest.mark.parametrize("bad", [0, -3, True, 1.5])
def test_a_step_budget_below_one_is_refused(dataset, tmp_path, bad):
    with pytest.raises(TrainingError, match=rf"max_steps must be an int >= 1 .*got {bad!r}"):
        train(tiny_spec("audio_only"), dataset, tmp_path / "run", max_steps=bad, progress=False)
    assert not (tmp_path / "run").exists()


def test_max_steps_0_on_the_command_line_is_an_error(dataset, tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:  # argparse: the flag's range, before anything runs
        main(["train", str(spec_file(tmp_path)), "--data", str(dataset), "--out", str(tmp_path / "run"),
              "--max-steps", "0", "--no-progress"])
    err = capsys.readouterr()
    assert stop.value.code == 2 and "argument --max-steps: expected an integer >= 1, got '0'" in err.err
    assert "Traceback" not in err.err
    assert "checkpoint" not in err.out and not (tmp_path / "run").exists()


DIE_SCRIPT = """
import os, sys
sys.path.insert(0, {tests!r})
from helpers import tiny_spec
import soundact.train.trainer as T
real_save = T.save_train_state
def save_then_die(path, state):  # like SIGKILL right after the first checkpoint: no buffers flushed, no finally
    real_save(path, state); os._exit(9)
T.save_train_state = save_then_die
T.train(tiny_spec("audio_only", checkpoint_every=1), {data!r}, {run!r}, max_steps=5, progress=False, log_every=100)
"""


def test_a_kill_before_the_first_logged_row_leaves_the_log_header(dataset, tmp_path):
    run = tmp_path / "run"
    code = DIE_SCRIPT.format(tests=str(ROOT / "tests"), data=str(dataset), run=str(run))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert proc.returncode == 9, proc.stderr[-2000:]
    assert (run / "metrics.csv").read_text().splitlines() == ["step,epoch,loss,lr,seconds,val_loss"]
    # resuming (with the budget it started with) appends below that header
    train(tiny_spec("audio_only", checkpoint_every=1), dataset, run, max_steps=5, progress=False, log_every=1)
    with open(run / "metrics.csv") as fh:
        assert [int(r["step"]) for r in csv.DictReader(fh)] == [2, 3, 4, 5]


def test_an_empty_log_left_by_an_older_kill_gets_its_header(dataset, tmp_path):
    run = tmp_path / "run"
    train(tiny_spec("audio_only"), dataset, run, max_steps=1, progress=False, log_every=100)
    (run / "metrics.csv").write_text("")
    train(tiny_spec("audio_only"), dataset, run, max_steps=1, progress=False, log_every=1)  # finished: no step
    assert (run / "metrics.csv").read_text().splitlines() == ["step,epoch,loss,lr,seconds,val_loss"]


def test_resuming_with_another_spec_is_a_soundact_error_naming_the_difference(dataset, tmp_path, capsys):
    run = tmp_path / "run"
    train(tiny_spec("audio_only"), dataset, run, max_steps=1, progress=False)
    with pytest.raises(SoundactError, match="holds a run of a different spec") as err:
        train(tiny_spec("audio_only", lr=5e-4), dataset, run, max_steps=2, progress=False)
    msg = str(err.value)
    assert f"training.lr: run {tiny_spec('audio_only').training.lr!r}, this spec 0.0005" in msg and "--overwrite" in msg
    code = main(["train", str(spec_file(tmp_path, lr=5e-4)), "--data", str(dataset), "--out", str(run),
                 "--max-steps", "2", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "different spec" in err and "Traceback" not in err


def test_a_run_folder_that_is_a_file_is_refused(dataset, tmp_path):
    (tmp_path / "run").write_text("not a folder")
    with pytest.raises(TrainingError, match="exists and is not a folder"):
        train(tiny_spec("audio_only"), dataset, tmp_path / "run", max_steps=1, progress=False)


# -- a run folder never collides with the user's files; a resume keeps its plan or is refused ------------------
def _bytes(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


@pytest.mark.parametrize("overwrite", [False, True])
def test_training_into_a_folder_of_user_files_named_like_a_run_s_is_refused(dataset, tmp_path, capsys, monkeypatch,
                                                                           overwrite):
    monkeypatch.chdir(tmp_path)
    spec = spec_file(tmp_path)  # the user's own spec.yaml, in the folder trained into
    (tmp_path / "metrics.csv").write_text("my,own\n1,2\n")
    before = _bytes(tmp_path)
    args = ["train", "spec.yaml", "--data", str(dataset), "--out", ".", "--max-steps", "1", "--no-progress"]
    assert main(args + (["--overwrite"] if overwrite else [])) == 2
    err = capsys.readouterr().err
    assert "is not a soundact run folder" in err and "spec.yaml, metrics.csv" in err and "new or empty" in err
    assert "Traceback" not in err and err.count("soundact train: error:") == 1
    assert _bytes(tmp_path) == before and spec.read_text() == before["spec.yaml"].decode()


def test_a_folder_with_other_files_is_trained_into_without_touching_them(dataset, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "notes.txt").write_text("mine")
    train(tiny_spec("audio_only"), dataset, run, max_steps=1, progress=False)
    assert (run / "notes.txt").read_text() == "mine" and (run / "run.json").is_file()
    train(tiny_spec("audio_only"), dataset, run, max_steps=1, progress=False, overwrite=True)
    assert (run / "notes.txt").read_text() == "mine"


def test_raising_the_step_budget_of_a_run_is_refused_and_changes_nothing(dataset, tmp_path, capsys):
    run = tmp_path / "run"
    train(tiny_spec("audio_only"), dataset, run, max_steps=2, progress=False)
    before = _bytes(run)
    with pytest.raises(TrainingError, match=r"was started for 2 steps and this run asks for 4 .*schedule") as err:
        train(tiny_spec("audio_only"), dataset, run, max_steps=4, progress=False)
    assert "new --out" in str(err.value)
    assert _bytes(run) == before
    code = main(["train", str(spec_file(tmp_path)), "--data", str(dataset), "--out", str(run), "--max-steps", "4",
                 "--no-progress"])
    assert code == 2 and "started for 2 steps" in capsys.readouterr().err
    assert _bytes(run) == before


def test_resuming_on_another_dataset_of_the_same_shape_is_refused(dataset, tmp_path):
    run, other = tmp_path / "run", tmp_path / "other.zarr"
    synthetic_store(other, seed=1)  # same episodes, steps and shapes; other values
    train(tiny_spec("audio_only", checkpoint_every=1), dataset, run, max_steps=3, progress=False)
    before = _bytes(run)
    with pytest.raises(TrainingError, match=r"was trained on another dataset .*episodes.zarr.*other\.zarr"):
        train(tiny_spec("audio_only", checkpoint_every=1), other, run, max_steps=3, progress=False)
    assert _bytes(run) == before


def test_the_same_dataset_moved_elsewhere_still_resumes(dataset, tmp_path):
    import shutil

    run, moved = tmp_path / "run", tmp_path / "moved.zarr"
    shutil.copytree(dataset, moved)
    train(tiny_spec("audio_only"), dataset, run, max_steps=1, progress=False)
    assert train(tiny_spec("audio_only"), moved, run, max_steps=1, progress=False).steps == 1


def test_a_run_from_before_the_run_record_resumes_and_gets_one(dataset, tmp_path):
    import json

    run = tmp_path / "run"
    train(tiny_spec("audio_only"), dataset, run, max_steps=1, progress=False)
    (run / "run.json").unlink()
    train(tiny_spec("audio_only"), dataset, run, max_steps=1, progress=False)
    record = json.loads((run / "run.json").read_text())
    assert record["format"] == "soundact-run/1" and record["total_steps"] == 1 and record["data"]["episodes"] == 3


def test_a_downloaded_checkpoint_beside_the_user_s_spec_is_not_a_run_folder(dataset, tmp_path):
    from soundact.checkpoint import save_policy
    from soundact.policy import SoundActPolicy

    folder = tmp_path / "mine"
    folder.mkdir()
    save_policy(folder / "model.safetensors", SoundActPolicy(tiny_spec("audio_only")))
    (folder / "spec.yaml").write_text("my notes")
    for overwrite in (False, True):
        with pytest.raises(TrainingError, match=r"not a soundact run folder .*spec.yaml"):
            train(tiny_spec("audio_only"), dataset, folder, max_steps=1, progress=False, overwrite=overwrite)
    assert (folder / "spec.yaml").read_text() == "my notes"


@pytest.mark.parametrize("text", ["the user's own notes\n", "{}", '{"format": "someone-else/1"}', "\xff\xfe"])
def test_a_run_json_that_is_not_a_run_record_is_the_user_s_file(dataset, tmp_path, text):
    """Only a soundact run record makes a folder a run's: a user's own run.json beside their files must not get
    them replaced."""
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "run.json").write_text(text)
    for overwrite in (False, True):
        with pytest.raises(TrainingError, match=r"not a soundact run folder .*training would write over the run.json"):
            train(tiny_spec("audio_only"), dataset, folder, max_steps=1, progress=False, overwrite=overwrite)
    assert [p.name for p in folder.iterdir()] == ["run.json"] and (folder / "run.json").read_text() == text
