"""The command line: user errors end in one clear line and exit status 2, never a traceback."""

from __future__ import annotations

import pytest

from helpers import CPU_PROFILE, SPECS
from soundact.cli import main


def test_train_on_a_missing_dataset_names_it(tmp_path, capsys):
    missing = tmp_path / "nowhere.zarr"
    code = main(["train", str(SPECS / "ours.yaml"), "--profile", str(CPU_PROFILE), "--data", str(missing),
                 "--out", str(tmp_path / "run"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "soundact train: error:" in err and "nowhere.zarr" in err
    assert "Traceback" not in err
    assert not (tmp_path / "run").exists()


def test_train_on_a_folder_that_is_not_a_dataset(tmp_path, capsys):
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "zarr.json").write_text("{not json")
    code = main(["train", str(SPECS / "ours.yaml"), "--data", str(junk), "--out", str(tmp_path / "run")])
    assert code == 2 and "junk" in capsys.readouterr().err


def test_eval_of_a_file_that_is_not_a_checkpoint(tmp_path, capsys):
    bogus = tmp_path / "model.safetensors"
    bogus.write_bytes(b"\x00" * 16)
    assert main(["eval", str(bogus)]) == 2
    assert "not a readable safetensors file" in capsys.readouterr().err


def test_an_invalid_spec_to_train_is_reported_with_its_path(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    text = (SPECS / "ours.yaml").read_text()
    assert "depth: 1" in text  # the typo below must land in the file, or this test proves nothing
    bad.write_text(text.replace("depth: 1", "dpeth: 1"))
    assert main(["train", str(bad), "--data", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "fusion.params.dpeth" in err


@pytest.mark.parametrize("argv", [["components", "--kind", "nope"], ["spec"], []])
def test_usage_errors_exit_2(argv):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2


def _tiny_checkpoint(tmp_path):
    from helpers import tiny_spec
    from soundact.checkpoint import save_policy
    from soundact.policy import SoundActPolicy

    path = tmp_path / "model.safetensors"
    save_policy(path, SoundActPolicy(tiny_spec()))
    return path


def test_head_weights_int8_and_compile_combine_only_with_int8_gemm(tmp_path, capsys, monkeypatch):
    import argparse

    from soundact import precision
    from soundact.checkpoint import load_policy
    from soundact.cli import apply_inference_flags

    monkeypatch.setattr(precision, "native_int8_gemm", lambda: (False, "the CPU (AVX2) has no AMX-INT8 or AVX512-VNNI"))
    code = main(["eval", str(_tiny_checkpoint(tmp_path)), "--head-weights", "int8", "--compile", "--episodes", "1"])
    err = capsys.readouterr().err
    assert code == 2 and "--compile and --head-weights int8" in err and "AVX2" in err and "Traceback" not in err
    monkeypatch.setattr(precision, "native_int8_gemm", lambda: (True, "faked"))
    policy = load_policy(_tiny_checkpoint(tmp_path))
    compiled: list[str] = []
    monkeypatch.setattr(type(policy), "compile_for_inference", lambda self, device, prec=None: compiled.append(device))
    apply_inference_flags(policy, argparse.Namespace(compile=True, head_weights="int8", device="cpu", precision="auto"))
    assert compiled == ["cpu"] and policy.head.cpu_weights == "int8"


def test_head_weights_flag_reaches_the_head(tmp_path):
    import argparse

    from soundact.checkpoint import load_policy
    from soundact.cli import apply_inference_flags

    policy = load_policy(_tiny_checkpoint(tmp_path))
    assert policy.head.cpu_weights == "auto"
    apply_inference_flags(policy, argparse.Namespace(compile=False, head_weights="int8", device="cpu", precision=None))
    assert policy.head.cpu_weights == "int8"
    with pytest.raises(ValueError, match="auto, fp32 or int8"):
        policy.set_head_weights("int4")
    from soundact.cli import CliError

    policy.set_head_weights("auto")
    with pytest.raises(CliError, match="--head-weights int8 is a CPU path"):
        apply_inference_flags(policy, argparse.Namespace(compile=False, head_weights="int8", device="cuda",
                                                         precision=None))
    assert policy.head.cpu_weights == "auto"  # refused before anything changed
