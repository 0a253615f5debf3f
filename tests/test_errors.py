"""One error root: every deliberate error is a soundact.SoundactError, which the CLI prints as one line (exit 2,
no traceback); anything else is a bug and keeps its traceback."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import shutil

import pytest
import torch
from safetensors.torch import load_file, save_file

import soundact
from helpers import synthetic_store, tiny_spec
from soundact import SoundactError
from soundact.cli import main
from soundact.specs import dump_spec


def soundact_modules():
    for info in pkgutil.walk_packages(soundact.__path__, "soundact."):
        if info.name.endswith("__main__"):
            continue
        yield importlib.import_module(info.name)


def test_every_public_error_class_of_the_library_is_a_soundact_error():
    found = {}
    for module in soundact_modules():
        for name, obj in vars(module).items():
            if inspect.isclass(obj) and issubclass(obj, BaseException) and obj.__module__ == module.__name__:
                found[f"{module.__name__}.{name}"] = obj
    public = {k: v for k, v in found.items() if not k.rsplit(".", 1)[1].startswith("_")}
    # the kinds the issue lists are all there: a rename must update this test, not silently drop a class
    for kind in ("specs.models.SpecError", "registry.RegistryError", "checkpoint.CheckpointError", "policy.ObservationError",
                 "encoders.weights.WeightsError", "errors.DatasetError", "normalizer.NormalizerError",
                 "cli.CliError", "data.sync.SyncError", "errors.TrainingError", "sim.errors.SimError",
                 "runtime.errors.RunnerClosedError"):
        assert f"soundact.{kind}" in public, kind
    # not user-facing errors, each for a reason: a script run in LeRobot's interpreter (it cannot import
    # soundact), a stand-in for sounddevice's own PortAudioError in the fake backend, and the control loop's
    # internal "episode over" signal, which never leaves the loop
    not_errors = {"soundact.benchmark.lerobot_probe.ProbeError", "soundact.robot.audio.FakePortAudioError",
                  "soundact.robot.loop.StopLoop"}
    outside = sorted(k for k, v in public.items() if not issubclass(v, SoundactError) and k not in not_errors)
    assert not outside, f"error classes outside the SoundactError root: {outside}"


def test_old_bases_are_kept_so_existing_handlers_still_catch():
    from soundact.checkpoint import CheckpointError
    from soundact.data.store import DatasetError
    from soundact.registry import RegistryError
    from soundact.specs import SpecError

    assert issubclass(SpecError, ValueError) and issubclass(CheckpointError, ValueError)
    assert issubclass(DatasetError, ValueError) and issubclass(RegistryError, LookupError)
    assert soundact.SoundactError is SoundactError and issubclass(SoundactError, Exception)


@pytest.fixture(scope="module")
def material(tmp_path_factory):
    """A dataset, a damaged copy, a spec file, a checkpoint with NaN weights and a truncated one."""
    from soundact.checkpoint import save_policy
    from soundact.policy import SoundActPolicy

    root = tmp_path_factory.mktemp("material")
    data = synthetic_store(root / "data.zarr").path
    damaged = root / "damaged.zarr"
    shutil.copytree(data, damaged)
    (damaged / "data" / "image" / "c" / "0" / "0" / "0" / "0").unlink()
    spec = root / "spec.yaml"
    spec.write_text(dump_spec(tiny_spec("audio_only")))
    good = save_policy(root / "good.safetensors", SoundActPolicy(tiny_spec("audio_only")))
    from safetensors import safe_open

    with safe_open(str(good), framework="pt") as fh:
        meta = fh.metadata()
    tensors = load_file(str(good))
    key = next(k for k, v in tensors.items() if v.is_floating_point())
    tensors[key] = torch.full_like(tensors[key], float("nan"))
    save_file(tensors, str(root / "nan.safetensors"), metadata=meta)
    (root / "cut.safetensors").write_bytes(good.read_bytes()[:1000])
    bad_name = root / "bad_name.yaml"
    bad_name.write_text(spec.read_text().replace(f"name: {tiny_spec('audio_only').name}", "name: ../../x", 1))
    return dict(root=root, data=data, damaged=damaged, spec=spec, nan=root / "nan.safetensors",
                cut=root / "cut.safetensors", bad_name=bad_name)


CASES = {
    "unknown spec name": (["train", "no_such_spec", "--data", "{data}", "--out", "{root}/r1"], "train", "no_such_spec"),
    "spec name escaping the run folder": (["spec", "show", "{bad_name}"], "spec", "letters, digits"),
    "missing dataset": (["train", "{spec}", "--data", "{root}/absent.zarr", "--out", "{root}/r2"], "train", "absent.zarr"),
    "dataset with a deleted chunk": (["train", "{spec}", "--data", "{damaged}", "--out", "{root}/r3", "--no-progress"],
                                     "train", "data/image: chunk file data/image/c/0/0/0/0"),
    "zero step budget (the Python API's check)": (["train", "{spec}", "--data", "{data}", "--out", "{root}/r4",
                                                    "--set", "training.epochs=0"], "train", "epochs"),
    "checkpoint with NaN weights": (["eval", "{nan}"], "eval", "non-finite"),
    "truncated checkpoint": (["eval", "{cut}"], "eval", "not a readable safetensors file"),
    "missing checkpoint": (["eval", "{root}/absent.safetensors"], "eval", "does not exist"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_through_the_cli_is_one_line_and_exit_2(material, capsys, case):
    argv, command, needle = CASES[case]
    argv = [a.format(**material) for a in argv]
    code = main(argv)
    out = capsys.readouterr()
    assert code == 2, out
    assert f"soundact {command}: error: " in out.err and needle in out.err
    assert "Traceback" not in out.err + out.out
    for run in ("r1", "r2", "r3", "r4"):
        assert not (material["root"] / run).exists()


def test_a_bug_keeps_its_traceback(monkeypatch):
    """Only SoundactError is turned into a message: an unexpected exception propagates (with its traceback)."""
    import soundact.cli.spec as spec_cli

    def boom(args):
        raise RuntimeError("a bug")

    monkeypatch.setattr(spec_cli, "show", boom)
    with pytest.raises(RuntimeError, match="a bug"):
        main(["spec", "show", "ours"])


def test_a_soundact_error_from_any_command_is_caught_once(monkeypatch, capsys):
    import soundact.cli.spec as spec_cli
    from soundact.normalizer import NormalizerError

    def fail(args):
        raise NormalizerError("the normaliser is not fitted")

    monkeypatch.setattr(spec_cli, "show", fail)
    assert main(["spec", "show", "ours"]) == 2
    assert capsys.readouterr().err.strip().endswith("soundact spec: error: the normaliser is not fitted")
