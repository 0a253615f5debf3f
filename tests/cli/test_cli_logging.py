"""The soundact command's logging: INFO by default, -v DEBUG, -q WARNING, on stderr; random backbones say so."""

from __future__ import annotations

import logging

import pytest
from safetensors.torch import save_file

from soundact.cli import main

TINY_CLIP = """\
name: tiny_clip
width: 64
observation: {n_obs_steps: 1, image_size: 32}
action: {horizon: 8, n_action_steps: 4}
vision_encoder:
  name: clip_vit
  params: {architecture: vit_xsmall_patch16_clip_224%s}
fusion: {name: concat, params: {}}
head: {name: mlp, params: {}}
"""
RANDOM = "WARNING: clip_vit is randomly initialised (no `weights` file in its params): it trains from scratch"


@pytest.fixture(autouse=True)
def _restore_logging():
    """main() configures the process's soundact logger; put it back so other tests see the default."""
    logger = logging.getLogger("soundact")
    level, handlers = logger.level, list(logger.handlers)
    yield
    logger.setLevel(level)
    logger.handlers[:] = handlers


def _spec(tmp_path, weights: str | None = None):
    path = tmp_path / "tiny_clip.yaml"
    path.write_text(TINY_CLIP % (f", weights: {weights}" if weights else ""))
    return str(path)


def test_a_random_clip_says_so_in_one_line_on_stderr(tmp_path, capsys):
    assert main(["spec", "validate", "--build", _spec(tmp_path)]) == 0
    out, err = capsys.readouterr()
    assert "ok" in out and RANDOM not in out
    assert err.count("randomly initialised") == 1 and RANDOM in err.splitlines()
    # -q keeps warnings
    assert main(["-q", "spec", "validate", "--build", _spec(tmp_path)]) == 0
    assert RANDOM in capsys.readouterr().err.splitlines()


def test_the_cpu_profiles_resnet_says_so_too(capsys):
    from helpers import SPECS

    assert main(["spec", "validate", "--build", str(SPECS / "ours.yaml"), "--profile", "cpu"]) == 0
    err = capsys.readouterr().err
    assert "WARNING: resnet18 is randomly initialised" in err and "clip_vit" not in err


def test_info_by_default_hidden_by_q_debug_with_v(tmp_path, capsys):
    import timm

    vit = timm.create_model("vit_xsmall_patch16_clip_224", pretrained=False, num_classes=0, img_size=32)
    save_file({k: v.clone() for k, v in vit.state_dict().items()}, str(tmp_path / "vit.safetensors"))
    spec = _spec(tmp_path, str(tmp_path / "vit.safetensors"))

    assert main(["spec", "validate", "--build", spec]) == 0
    err = capsys.readouterr().err
    assert f"INFO: clip_vit: loaded weights from {tmp_path / 'vit.safetensors'}" in err
    assert "randomly initialised" not in err

    assert main(["--quiet", "spec", "validate", "--build", spec]) == 0
    assert capsys.readouterr().err == ""

    assert main(["-v", "spec", "validate", "--build", spec]) == 0
    assert "INFO: clip_vit: loaded weights" in capsys.readouterr().err
    assert logging.getLogger("soundact").getEffectiveLevel() == logging.DEBUG
    logging.getLogger("soundact.test").debug("a debug line")
    assert "DEBUG: a debug line" in capsys.readouterr().err


def test_v_and_q_exclude_each_other(capsys):
    with pytest.raises(SystemExit) as e:
        main(["-v", "-q", "components"])
    assert e.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_repeated_runs_do_not_stack_handlers(tmp_path, capsys):
    for _ in range(2):
        assert main(["spec", "validate", "--build", _spec(tmp_path)]) == 0
    assert capsys.readouterr().err.count(RANDOM) == 2  # one per run, not one per handler
