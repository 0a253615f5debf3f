"""``soundact spec validate`` and ``show`` at the boundaries: a plugin whose validator or constructor raises
anything but ValueError breaks only its own file; sizes have upper bounds; a structural error does not hide the
params' problems; ``show`` notes where an overlay masked an invalid field of the base spec."""

from __future__ import annotations

import pytest
import yaml
from pydantic import Field, field_validator, model_validator

from fuzz.fuzz_common import refused, run_cli, snapshot
from helpers import SPECS, tiny_spec
from soundact.encoders.audio.stft_magnitude import StftMagnitudeEncoder, StftMagnitudeParams
from soundact.registry import registry
from soundact.specs import SpecError, dump_spec, load_spec

ERRORS = {"TypeError": TypeError, "RuntimeError": RuntimeError, "KeyError": KeyError,
          "ZeroDivisionError": ZeroDivisionError, "AttributeError": AttributeError}


def _plugin(where: str, error: type[Exception]) -> type:
    """An audio encoder whose params validator (field or model) or constructor raises ``error``."""

    class BuggyParams(StftMagnitudeParams):
        level: int = Field(1, description="a field with a buggy validator")

        @field_validator("level")
        @classmethod
        def _field(cls, v):
            if where == "field":
                raise error("the plugin's field validator broke")
            return v

        @model_validator(mode="after")
        def _model(self):
            if where == "model":
                raise error("the plugin's model validator broke")
            return self

    class BuggyEncoder(StftMagnitudeEncoder):
        def __init__(self, params, **context):
            if where == "constructor":
                raise error("the plugin's constructor broke")
            super().__init__(params, **context)

    BuggyEncoder.Params = BuggyParams
    return BuggyEncoder


def _spec_file(folder, name: str, encoder: str) -> str:
    data = yaml.safe_load(dump_spec(tiny_spec("audio_only")))
    data["name"] = name
    params = {"backbone": {"channels": [8, 8, 16, 16]}, "mlp_hidden": 32}
    if encoder == "buggy_encoder":
        params["level"] = 2  # given, so its validator runs (pydantic does not validate defaults)
    data["audio_encoder"] = {"name": encoder, "params": params}
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.parametrize("error", sorted(ERRORS))
@pytest.mark.parametrize("where", ["field", "model", "constructor"])
def test_a_buggy_plugin_breaks_only_its_own_file(tmp_path, capsys, where, error):
    with registry("audio_encoder").injected("buggy_encoder", _plugin(where, ERRORS[error]), origin="buggy==0.1"):
        bad = _spec_file(tmp_path, "uses_buggy", "buggy_encoder")
        good = _spec_file(tmp_path, "uses_builtin", "stft_magnitude")
        before = snapshot(tmp_path)
        # constructor checks run only when the model is built: plain validate accepts a constructor bug
        code, out, err = run_cli(["spec", "validate", bad, good], capsys)
        if where == "constructor":
            assert code == 0 and out.count("ok  ") == 2, err
        else:
            assert code == 1 and f"ok  {good}" in out and f"ok  {bad}" not in out
        code_b, out_b, err_b = run_cli(["spec", "validate", "--build", bad, good], capsys)
        assert snapshot(tmp_path) == before
    assert code_b == 1 and f"ok  {good}" in out_b and f"ok  {bad}" not in out_b, err_b
    report = err if where != "constructor" else err_b
    assert "Traceback" not in err + err_b
    # the component's slot, the plugin's class that raised (its params model, or the component) and origin, the
    # exception's type and message
    culprit = "BuggyEncoder" if where == "constructor" else "BuggyParams"
    assert f"{bad}" in report and "audio_encoder" in report and culprit in report and "buggy==0.1" in report
    assert f"raised {error}" in report and "broke" in report
    assert err_b.rstrip().endswith("1 of 2 spec file(s) invalid")


def test_a_buggy_plugin_is_a_spec_error_through_the_python_api():
    from soundact.policy import SoundActPolicy

    with registry("audio_encoder").injected("buggy_encoder", _plugin("constructor", RuntimeError)):
        data = yaml.safe_load(dump_spec(tiny_spec("audio_only")))
        data["audio_encoder"] = {"name": "buggy_encoder", "params": {}}
        spec = load_spec(data)
        err = refused(lambda: SoundActPolicy(spec), "building a buggy plugin", SpecError)
    assert "audio_encoder" in str(err) and "RuntimeError" in str(err)
    assert isinstance(err.__cause__, RuntimeError)  # kept for whoever debugs the plugin


BOUNDS = [("width", 10**13, "16384", 16384), ("observation.image_size", 5000, "4096", 4096),
          ("observation.audio_rate", 10**6, "384000", 384000), ("observation.audio_seconds", 61.0, "60", 60.0),
          ("action.horizon", 10**5, "1024", 1024), ("training.batch_size", 10**6, "65536", 65536),
          ("head.params.down_dims", [64, 10**6], "16384", [64, 16384]),
          ("audio_encoder.params.backbone.channels", [8, 8, 16, 10**5], "16384", [8, 8, 16, 16384])]


@pytest.mark.parametrize("path,value,bound,largest", BOUNDS, ids=[b[0] for b in BOUNDS])
def test_sizes_have_upper_bounds_named_in_the_message(tmp_path, capsys, path, value, bound, largest):
    data = yaml.safe_load((SPECS / "ours.yaml").read_text())
    *parents, last = path.split(".")
    node = data
    for part in parents:
        node = node.setdefault(part, {})
    node[last] = value
    file = tmp_path / "big.yaml"
    file.write_text(yaml.safe_dump(data))
    code, _, err = run_cli(["spec", "validate", str(file)], capsys)
    assert code == 1 and path in err and bound in err, err
    node[last] = largest  # the bound itself is accepted
    assert load_spec(data).name == "ours"


def test_a_structural_error_does_not_hide_the_params_problems():
    data = yaml.safe_load((SPECS / "ours.yaml").read_text())
    data["observation"]["image_sise"] = 64  # structural: an unknown field
    data["width"] = "wide"  # structural: a wrong type
    data["head"]["params"]["kernel_size"] = 4  # params: even
    data["fusion"]["name"] = "attenton"  # params: unknown component
    err = refused(lambda: load_spec(data), "two kinds of problems", SpecError)
    for needle in ("observation.image_sise", "width", "head.params.kernel_size", "fusion.name"):
        assert needle in str(err)
    assert len(err.problems) == 4 and "4 problems" in str(err)


def test_spec_show_notes_every_field_an_overlay_masked(tmp_path, capsys):
    data = yaml.safe_load((SPECS / "ours.yaml").read_text())
    data["observation"]["image_size"] = -5  # replaced by the CPU profile's 64
    data["vision_encoder"]["params"]["freeze"] = "maybe"  # clip_vit is replaced by resnet18 with its own params
    base = tmp_path / "base.yaml"
    base.write_text(yaml.safe_dump(data))
    code, out, err = run_cli(["spec", "show", str(base), "--profile", "cpu"], capsys)
    assert code == 0, err
    shown = yaml.safe_load(out)  # stdout stays YAML: the notes are on stderr
    assert shown["observation"]["image_size"] == 64 and shown["vision_encoder"]["name"] == "resnet18"
    notes = [line for line in err.splitlines() if line.startswith("note: ")]
    assert len(notes) == 2, err
    assert any("observation.image_size" in n and "-5" in n and "masked by overlay cpu" in n for n in notes), notes
    assert any("vision_encoder.params.freeze" in n and "masked by overlay cpu" in n for n in notes), notes
    # nothing masked, nothing noted
    code, out, err = run_cli(["spec", "show", str(SPECS / "ours.yaml"), "--profile", "cpu"], capsys)
    assert code == 0 and "note:" not in err
    code, out, err = run_cli(["spec", "show", str(base)], capsys)  # without the overlay it is simply invalid
    assert code == 2 and "observation.image_size" in err and "Traceback" not in err


def test_validate_names_a_path_too_long_or_a_folder(tmp_path, capsys):
    long_name = str(tmp_path / ("x" * 300 + ".yaml"))
    code, out, err = run_cli(["spec", "validate", long_name, str(tmp_path), str(SPECS / "ours.yaml")], capsys)
    assert code == 1 and "Traceback" not in err and out.count("ok  ") == 1
    assert "not a file" in err and "2 of 3" in err
