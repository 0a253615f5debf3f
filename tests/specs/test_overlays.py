"""Spec composition by overlays: load_spec(spec, *overlays), the profile syntax, the CLI flags, the record."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from pydantic import Field

from helpers import SPECS, synthetic_store, tiny_spec
from soundact.specs import (
    BUILTIN_SPECS,
    ComponentParams,
    PolicySpec,
    SpecError,
    apply_profile,
    dump_spec,
    load_spec,
    parse_assignment,
    read_yaml,
    resolve_spec,
    same_spec,
)

RESOLVED = Path(__file__).resolve().parents[1] / "data" / "resolved"
# expected file suffix -> the overlays that make it
COMPOSITIONS = {"": (), "__cpu": ("cpu",), "__cpu__tiny": ("cpu", "tiny")}


def _without_record(spec: PolicySpec) -> str:
    return yaml.safe_dump(spec.model_dump(mode="json", exclude={"composed_from"}), sort_keys=False)


# -- the built-in specs resolve exactly as they did before overlays -------------------------------------------------
def test_every_builtin_spec_has_its_expected_resolved_files():
    specs = sorted(p.stem for p in BUILTIN_SPECS.glob("*.yaml"))
    expected = sorted(p.stem for p in RESOLVED.glob("*.yaml"))
    assert expected == sorted(f"{s}{suffix}" for s in specs for suffix in COMPOSITIONS), (
        "tests/data/resolved/ holds one file per built-in spec and composition (see its README)")


@pytest.mark.parametrize("suffix", sorted(COMPOSITIONS))
@pytest.mark.parametrize("name", sorted(p.stem for p in BUILTIN_SPECS.glob("*.yaml")))
def test_builtin_spec_resolves_as_the_old_composition_did(name, suffix):
    expected = RESOLVED / f"{name}{suffix}.yaml"
    if not expected.is_file():
        pytest.fail(f"{expected} is missing: generate it with the composition code it must agree with")
    spec = load_spec(name, *COMPOSITIONS[suffix])
    assert _without_record(spec) == expected.read_text()
    assert spec.composed_from == [name, *COMPOSITIONS[suffix]]


# -- each kind of overlay --------------------------------------------------------------------------------------------
def test_each_kind_of_overlay(tmp_path):
    profile = tmp_path / "small.yaml"
    profile.write_text("width: 64\ncomponents: {attention: {heads: 2}, paper_attention: {heads: 2}}\n")
    spec = load_spec("ours", profile, {"training": {"seed": 9}}, "training.epochs=3", Path("cpu"),
                     "head.params.down_dims=[16, 32]", "augmentations.0.params.p=1.0")
    assert spec.width == 128 and spec.fusion.params["heads"] == 4  # the cpu profile came after the file
    assert spec.training.seed == 9 and spec.training.epochs == 20  # and after the assignment
    assert spec.head.params["down_dims"] == [16, 32]
    assert spec.augmentations[0].name == "spatial_noise" and spec.augmentations[0].params["p"] == 1.0
    assert spec.composed_from == ["ours", str(profile), "{training: {seed: 9}}", "training.epochs=3", "cpu",
                                  "head.params.down_dims=[16, 32]", "augmentations.0.params.p=1.0"]


def test_overlays_apply_in_order_and_the_last_wins():
    assert load_spec("ours", "training.epochs=3", "training.epochs=4").training.epochs == 4
    assert load_spec("ours", "training.epochs=4", "cpu").training.epochs == 20
    assert load_spec("ours", "cpu", "training.epochs=4").training.epochs == 4


def test_a_spec_can_be_a_dict_or_a_resolved_spec_and_inputs_are_not_changed():
    raw = read_yaml(SPECS / "ours.yaml")
    before = yaml.safe_dump(raw)
    over = {"components": {"stft_magnitude": {"mlp_hidden": 64}}}
    spec = load_spec(raw, over)
    assert spec.audio_encoder.params["mlp_hidden"] == 64
    assert yaml.safe_dump(raw) == before and over == {"components": {"stft_magnitude": {"mlp_hidden": 64}}}
    seeded = load_spec(spec, "training.seed=7")
    assert seeded.training.seed == 7 and spec.training.seed == 0
    assert seeded.composed_from == spec.composed_from + ["training.seed=7"]


def test_assignments_parse_their_value_as_yaml():
    assert parse_assignment("training.lr=3.0e-4") == {"training": {"lr": 3.0e-4}}
    assert load_spec("ours", "training.lr=3e-4").training.lr == 3e-4  # YAML 1.1 reads "3e-4" as a string
    assert parse_assignment("head.params.down_dims=[16,32]") == {"head": {"params": {"down_dims": [16, 32]}}}
    assert parse_assignment("augmentations.1.name=x") == {"augmentations": {1: {"name": "x"}}}
    assert parse_assignment("vision_encoder=null") == {"vision_encoder": None}
    for bad in ("=3", "training..lr=1", "training.epochs"):
        with pytest.raises(SpecError, match="expected key.path=value"):
            parse_assignment(bad)
    with pytest.raises(SpecError, match="not valid YAML"):
        parse_assignment("head.params.down_dims=[16,")


def test_a_bad_overlay_says_which_and_what():
    with pytest.raises(SpecError, match="built-in profile name.*cpu, tiny"):
        load_spec("ours", "gpu")
    with pytest.raises(SpecError, match="an overlay is a YAML file.*got int"):
        load_spec("ours", 3)
    with pytest.raises(SpecError, match=r"augmentations\.7: index 7 is out of range: the list has 3 entries"):
        load_spec("ours", "augmentations.7.params.p=1")


# -- validation happens once, on the composed result -----------------------------------------------------------------
def test_an_invalid_field_from_an_overlay_is_named():
    with pytest.raises(SpecError) as err:
        load_spec("ours", "cpu", "training.epochs=0")
    assert err.value.problems[0][0] == "training.epochs"
    assert "ours + cpu + training.epochs=0" in str(err.value)
    with pytest.raises(SpecError, match=r"widht: unknown field. Did you mean 'width'"):
        load_spec("ours", {"widht": 3})
    with pytest.raises(SpecError, match="^mine: invalid spec"):
        load_spec("ours", "training.batch_size=0", source="mine")


def test_an_overlay_can_fix_what_the_next_one_needs():
    # only the composed result is validated: an intermediate state may be incomplete
    spec = load_spec("ours", "head=null", "head={name: mlp}")
    assert spec.head.name == "mlp" and "hidden_dims" in spec.head.params


# -- the profile syntax: by component name -------------------------------------------------------------------------
class _PluginParams(ComponentParams):
    # a third-party encoder without backbone / mlp_hidden / input_pool
    taps: int = Field(3, ge=1)


class _PluginEncoder:
    Params = _PluginParams


@pytest.fixture
def plugin_encoder():
    from soundact.registry import registry

    with registry("audio_encoder").injected("tap_encoder", _PluginEncoder, origin="test"):
        yield "tap_encoder"


def test_a_component_the_profile_does_not_name_is_untouched(plugin_encoder):
    raw = read_yaml(SPECS / "ours.yaml")
    raw["audio_encoder"] = {"name": plugin_encoder, "params": {"taps": 5}}
    for profiles in (("cpu",), ("cpu", "tiny")):
        spec = load_spec(raw, *profiles)
        assert spec.audio_encoder.name == plugin_encoder
        assert spec.audio_encoder.params == {"taps": 5}
        assert spec.vision_encoder.name == "resnet18" and spec.width == (128 if len(profiles) == 1 else 32)
    # and a profile of its own reaches it by name
    spec = load_spec(raw, "cpu", {"components": {plugin_encoder: {"taps": 2}, "stft_magnitude": {"mlp_hidden": 1}}})
    assert spec.audio_encoder.params == {"taps": 2}


def test_replace_swaps_a_component_by_name_and_its_params_follow_the_new_name():
    over = {"replace": {"clip_vit": "small_vit"}, "components": {"small_vit": {"depth": 2}, "clip_vit": {"x": 1}}}
    spec = load_spec("ours", over)
    assert spec.vision_encoder.name == "small_vit" and spec.vision_encoder.params["depth"] == 2
    assert spec.audio_encoder.name == "stft_magnitude"
    # a spec without that component is not given one
    assert load_spec("audio_only", over).vision_encoder is None
    assert load_spec("vision_only", "cpu").audio_encoder is None


def test_augmentations_are_adjusted_by_name():
    spec = load_spec("background_aug", {"components": {"spatial_noise": {"p": 1.0}, "background_noise": {"p": 0.25}}})
    assert [a.name for a in spec.augmentations] == ["background_noise", "random_crop", "color_jitter"]
    assert spec.augmentations[0].params["p"] == 0.25
    with pytest.raises(SpecError, match="augmentations are adjusted by name under components"):
        load_spec("ours", {"augmentations": {"spatial_noise": {"p": 1.0}}})
    # a list replaces the whole list
    assert load_spec("ours", {"augmentations": []}).augmentations == []


def test_names_of_components_in_a_profile_must_be_registered():
    with pytest.raises(SpecError, match=r"components\.stft_magnitud: no registered component.*'stft_magnitude'"):
        load_spec("ours", {"components": {"stft_magnitud": {"mlp_hidden": 3}}})
    with pytest.raises(SpecError, match=r"replace\.clip_vit.*expected the new component's name"):
        load_spec("ours", {"replace": {"clip_vit": {"name": "resnet18"}}})
    with pytest.raises(SpecError, match=r"components\.log_mel: expected a mapping"):
        load_spec("ours", {"components": {"log_mel": 3}})


def test_name_suffix_appends_and_a_prefixed_name_is_refused():
    assert load_spec("ours", {"name_suffix": "@x"}, {"name_suffix": "+y"}).name == "ours@x+y"
    assert load_spec("ours", "name=mine").name == "mine"
    with pytest.raises(SpecError, match="name_suffix: '@cpu'"):
        load_spec("ours", {"name": "@cpu"})


def test_a_slot_edit_names_the_spec_s_own_slot():
    # params for a slot the spec has merge; another name replaces the component; a slot it lacks is an error
    assert load_spec("ours", {"audio_encoder": {"params": {"mlp_hidden": 9}}}).audio_encoder.params["mlp_hidden"] == 9
    assert load_spec("ours", "head.name=mlp").head.params["hidden_dims"] == [512, 512]
    with pytest.raises(SpecError, match="the spec has no audio_encoder to adjust"):
        load_spec("vision_only", "audio_encoder.params.mlp_hidden=9")
    added = load_spec("vision_only", "audio_encoder={name: stft_magnitude}")
    assert added.audio_encoder.name == "stft_magnitude"


def test_the_old_profile_syntax_is_not_silently_applied_to_a_spec_without_the_slot():
    with pytest.raises(SpecError, match="the spec has no vision_encoder to adjust"):
        apply_profile(read_yaml(SPECS / "audio_only.yaml"), {"vision_encoder": {"params": {"mlp_hidden": 1}}}, "old")


# -- the tiny profile ------------------------------------------------------------------------------------------------
def test_tiny_is_the_test_model_and_the_quick_demo_uses_it():
    from soundact.experiments.demo import QUICK

    spec = tiny_spec("ours")
    assert spec.composed_from == ["ours", "cpu", "tiny"] and spec.name == "ours@cpu@tiny"
    assert (spec.width, spec.observation.image_size, spec.training.batch_size) == (32, 32, 4)
    assert QUICK.overlays == ("tiny",)
    assert tiny_spec("ours", lr=5e-4).training.lr == 5e-4


# -- the record --------------------------------------------------------------------------------------------------------
def test_the_record_survives_a_dump_and_is_not_part_of_equality(tmp_path):
    spec = load_spec("ours", "cpu", "training.epochs=2")
    path = tmp_path / "resolved.yaml"
    path.write_text(dump_spec(spec))
    again = load_spec(path)
    assert again.composed_from == ["ours", "cpu", "training.epochs=2"]  # a resolved spec keeps its history
    assert load_spec(path, "training.seed=1").composed_from[-1] == "training.seed=1"
    other_way = load_spec("ours", {"training": {"epochs": 2}}, "cpu", "training.epochs=2")
    assert other_way.composed_from != spec.composed_from
    assert other_way == spec and same_spec(other_way, spec) and same_spec(dump_spec(other_way), spec)
    assert not same_spec(load_spec("ours", "cpu"), spec)
    assert spec != load_spec("ours", "cpu") and spec != "ours"


def test_a_spec_written_before_the_record_still_loads_and_matches():
    spec = load_spec("audio_only", "cpu")
    old = spec.model_dump(mode="json")
    del old["composed_from"]
    old_text = yaml.safe_dump(old, sort_keys=False)
    assert resolve_spec(yaml.safe_load(old_text)).composed_from == []
    assert same_spec(old_text, spec) and resolve_spec(old) == spec
    with pytest.raises(SpecError, match="composed_from: recorded by load_spec"):
        load_spec("ours", {"composed_from": ["x"]})


def test_resume_accepts_the_same_spec_composed_another_way(tmp_path):
    from soundact.train.trainer import train

    data, run = tmp_path / "episodes.zarr", tmp_path / "run"
    synthetic_store(data)
    from helpers import train_until

    train_until(tiny_spec("audio_only"), data, run, max_steps=2, stop_after=1, progress=False)
    same = load_spec("audio_only", "cpu", "tiny", "training.epochs=1", "training.warmup_steps=2")
    assert same.composed_from != tiny_spec("audio_only").composed_from
    assert train(same, data, run, max_steps=2, progress=False).steps == 2
    with pytest.raises(Exception, match="different spec"):
        train(load_spec("audio_only", "cpu", "tiny", "training.lr=0.5"), data, run, max_steps=3, progress=False)


# -- the CLI ----------------------------------------------------------------------------------------------------------
def test_train_flags_are_validated_overlays(tmp_path, capsys):
    from soundact.cli import main

    for flags, field in ((["--epochs", "0"], "training.epochs"), (["--batch-size", "0"], "training.batch_size"),
                         (["--set", "training.lr=-1"], "training.lr")):
        code = main(["train", "ours", "--profile", "cpu", *flags, "--data", str(tmp_path / "none.zarr"),
                     "--out", str(tmp_path / "run")])
        err = capsys.readouterr().err
        assert code == 2 and f"  {field}: " in err, err
    assert not (tmp_path / "run").exists()
    assert main(["train", "ours", "--set", "epochs", "--data", str(tmp_path)]) == 2
    assert "expected key.path=value" in capsys.readouterr().err


def test_spec_show_and_validate_stack_profiles_and_sets(capsys):
    from soundact.cli import main

    assert main(["spec", "show", "ours", "--profile", "cpu", "--profile", "tiny", "--set", "training.seed=5",
                 "--set", "components.diffusion_unet.kernel_size=3"]) == 0
    shown = yaml.safe_load(capsys.readouterr().out)
    assert shown["name"] == "ours@cpu@tiny" and shown["width"] == 32 and shown["training"]["seed"] == 5
    assert shown["head"]["params"]["kernel_size"] == 3
    assert shown["composed_from"] == ["ours", "cpu", "tiny", "training.seed=5",
                                      "components.diffusion_unet.kernel_size=3"]
    assert main(["spec", "validate", "ours", "vision_only", "--profile", "cpu", "--set", "width=4"]) == 1
    err = capsys.readouterr().err
    assert err.count("width: Input should be greater than or equal to 8") == 2
